//! The step-log format: chunks of fixed-size records, one record per decision, holding what an
//! offline replay needs to recompute any learner's features and rewards: the tick, **all 46 raw
//! sensors**, the action taken, its behaviour probability and flags. With every sensor in the
//! log, a demon that was never on the robot (another reward, γ, λ or feature set) can be
//! learned offline from any log (thesis §5.4).
//!
//! The robot keeps the chunks in a ring (`critter-app`'s `step_log`), serves them as a byte
//! stream of whole chunk slots through `Command::ReadLog`, and the host's `logs pull` and
//! `replay` read them with this module (Rust) or `critter_protocol.step_log` (Python); the
//! golden vectors in `protocol/vectors/step_log.json` hold both sides to one format.
//!
//! Chunk layout, little-endian ([`CHUNK_BYTES`] per slot, [`CHUNK_HEADER_BYTES`] of header):
//!
//! | offset | field | |
//! |---|---|---|
//! | 0 | `seq: u32` | chunk sequence number, from 0 per epoch, never reused |
//! | 4 | `epoch: u16` | log epoch: a new one starts when the bank's config or ranges change |
//! | 6 | `record_len: u8` | bytes per record, [`RECORD_BYTES`] |
//! | 7 | `records: u8` | records in this chunk, at most [`RECORDS_PER_CHUNK`] |
//! | 8 | `first_decision: u32` | decision index (from 0 per epoch) of the first record |
//! | 12 | `crc: u32` | CRC-32 (ISO-HDLC, zlib's) over bytes 0..12 and the records |
//! | 16 | records | the rest of the slot reads as 0 |
//!
//! Record ([`RECORD_BYTES`] = 100): `tick: u32, action: u8, flags: u8, mu_q15: u16`, then the
//! 46 raw sensors as i16 in canonical order ([`crate::sensors`]). `flags` holds the [`flag`]
//! bits in its low nibble and the last-action feature (the action before this one) in its high
//! nibble. `mu_q15` is the behaviour policy's probability of `action`, Q15 (32768 = 1).

use crate::sensors::SENSOR_COUNT;
use crc::{Crc, CRC_32_ISO_HDLC};

/// Bytes per chunk slot.
pub const CHUNK_BYTES: usize = 1024;
/// Bytes of chunk header.
pub const CHUNK_HEADER_BYTES: usize = 16;
/// Bytes of a record before its sensors.
pub const RECORD_HEADER_BYTES: usize = 8;
/// Bytes per record: the header and all 46 sensors.
pub const RECORD_BYTES: usize = RECORD_HEADER_BYTES + 2 * SENSOR_COUNT;
/// Records in a full chunk (10: 1016 of the 1024 bytes used).
pub const RECORDS_PER_CHUNK: usize = (CHUNK_BYTES - CHUNK_HEADER_BYTES) / RECORD_BYTES;

/// The record flags (low nibble of [`Record::flags`]).
pub mod flag {
    /// This decision completed a transition that every learner was updated with.
    pub const LEARNED: u8 = 1 << 0;
    /// An episode starts here (first decision after start, resume or fault): no transition
    /// ends at this record and the traces were cleared.
    pub const EPISODE_START: u8 = 1 << 1;
    /// The action came from an evaluated greedy policy, not the behaviour policy.
    pub const EVALUATING: u8 = 1 << 2;
    /// The robot was in a fault state (wheels stopped, learning paused).
    pub const FAULTED: u8 = 1 << 3;
    /// The last-action feature sits in the high nibble, from this bit.
    pub const LAST_ACTION_SHIFT: u8 = 4;
}

const CRC32: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// Why bytes are not a valid chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogFormatError {
    /// Fewer bytes than the header says the chunk holds: the pull was cut off; pull again.
    Truncated,
    /// The header's record length is not [`RECORD_BYTES`]: a log of another format version;
    /// use the host and firmware of one release.
    WrongRecordLen {
        /// The record length found.
        found: u8,
    },
    /// More records than a chunk holds: the header is corrupt.
    TooManyRecords {
        /// The count found.
        found: u8,
    },
    /// The CRC does not match the bytes: corrupted in memory or on the way; pull it again.
    BadCrc {
        /// CRC in the header.
        stored: u32,
        /// CRC of the bytes.
        computed: u32,
    },
}

impl core::fmt::Display for LogFormatError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            LogFormatError::Truncated => {
                f.write_str("log chunk cut off before its last record: pull it again")
            }
            LogFormatError::WrongRecordLen { found } => write!(
                f,
                "log records of {found} bytes, this version reads {RECORD_BYTES}: use host and firmware of one release"
            ),
            LogFormatError::TooManyRecords { found } => write!(
                f,
                "log chunk claims {found} records, at most {RECORDS_PER_CHUNK} fit: the header is corrupt"
            ),
            LogFormatError::BadCrc { stored, computed } => write!(
                f,
                "log chunk CRC {stored:#010x} does not match its bytes ({computed:#010x}): corrupted; pull it again"
            ),
        }
    }
}

/// A chunk's header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkHeader {
    /// Sequence number, from 0 per epoch.
    pub seq: u32,
    /// Log epoch.
    pub epoch: u16,
    /// Records in the chunk.
    pub records: u8,
    /// Decision index of the first record.
    pub first_decision: u32,
    /// CRC-32 of the header's first 12 bytes and the records.
    pub crc: u32,
}

impl ChunkHeader {
    /// Bytes the chunk uses: header and records.
    pub fn used_bytes(&self) -> usize {
        CHUNK_HEADER_BYTES + usize::from(self.records) * RECORD_BYTES
    }

    /// Writes the header into the first [`CHUNK_HEADER_BYTES`] of `chunk` (CRC as given).
    pub fn write(&self, chunk: &mut [u8; CHUNK_BYTES]) {
        chunk[0..4].copy_from_slice(&self.seq.to_le_bytes());
        chunk[4..6].copy_from_slice(&self.epoch.to_le_bytes());
        chunk[6] = RECORD_BYTES as u8;
        chunk[7] = self.records;
        chunk[8..12].copy_from_slice(&self.first_decision.to_le_bytes());
        chunk[12..16].copy_from_slice(&self.crc.to_le_bytes());
    }

    /// Reads and checks a chunk's header: record length, record count, that the bytes hold
    /// every record, and the CRC.
    pub fn read(chunk: &[u8]) -> Result<Self, LogFormatError> {
        if chunk.len() < CHUNK_HEADER_BYTES {
            return Err(LogFormatError::Truncated);
        }
        let u32_at =
            |i: usize| u32::from_le_bytes([chunk[i], chunk[i + 1], chunk[i + 2], chunk[i + 3]]);
        if usize::from(chunk[6]) != RECORD_BYTES {
            return Err(LogFormatError::WrongRecordLen { found: chunk[6] });
        }
        if usize::from(chunk[7]) > RECORDS_PER_CHUNK {
            return Err(LogFormatError::TooManyRecords { found: chunk[7] });
        }
        let header = Self {
            seq: u32_at(0),
            epoch: u16::from_le_bytes([chunk[4], chunk[5]]),
            records: chunk[7],
            first_decision: u32_at(8),
            crc: u32_at(12),
        };
        let used = chunk
            .get(..header.used_bytes())
            .ok_or(LogFormatError::Truncated)?;
        let computed = chunk_crc(used);
        if computed != header.crc {
            return Err(LogFormatError::BadCrc {
                stored: header.crc,
                computed,
            });
        }
        Ok(header)
    }
}

/// One decision of the log.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Record {
    /// Tick of the decision.
    pub tick: u32,
    /// Action taken.
    pub action: u8,
    /// [`flag`] bits, and the last action in the high nibble.
    pub flags: u8,
    /// Behaviour probability of `action`, Q15.
    pub mu_q15: u16,
    /// All raw sensors of the tick.
    pub sensors: [i16; SENSOR_COUNT],
}

impl Record {
    /// The last-action feature (the action before this one).
    pub fn last_action(&self) -> u8 {
        self.flags >> flag::LAST_ACTION_SHIFT
    }

    /// Writes the record as record `index` of `chunk`.
    pub fn write(&self, chunk: &mut [u8; CHUNK_BYTES], index: usize) {
        let start = CHUNK_HEADER_BYTES + index.min(RECORDS_PER_CHUNK - 1) * RECORD_BYTES;
        let rec = &mut chunk[start..start + RECORD_BYTES];
        rec[0..4].copy_from_slice(&self.tick.to_le_bytes());
        rec[4] = self.action;
        rec[5] = self.flags;
        rec[6..8].copy_from_slice(&self.mu_q15.to_le_bytes());
        for (i, x) in self.sensors.iter().enumerate() {
            let at = RECORD_HEADER_BYTES + 2 * i;
            rec[at..at + 2].copy_from_slice(&x.to_le_bytes());
        }
    }

    /// Reads record `index` of a chunk whose header has been read; `None` past its records.
    pub fn read(chunk: &[u8], header: &ChunkHeader, index: usize) -> Option<Self> {
        if index >= usize::from(header.records) {
            return None;
        }
        let start = CHUNK_HEADER_BYTES + index * RECORD_BYTES;
        let rec = chunk.get(start..start + RECORD_BYTES)?;
        let mut sensors = [0i16; SENSOR_COUNT];
        for (i, s) in sensors.iter_mut().enumerate() {
            let at = RECORD_HEADER_BYTES + 2 * i;
            *s = i16::from_le_bytes([rec[at], rec[at + 1]]);
        }
        Some(Self {
            tick: u32::from_le_bytes([rec[0], rec[1], rec[2], rec[3]]),
            action: rec[4],
            flags: rec[5],
            mu_q15: u16::from_le_bytes([rec[6], rec[7]]),
            sensors,
        })
    }
}

/// The CRC of a chunk's used bytes: over its first 12 header bytes and its records (the CRC
/// field excluded).
pub fn chunk_crc(used: &[u8]) -> u32 {
    let mut digest = CRC32.digest();
    digest.update(&used[..12.min(used.len())]);
    digest.update(used.get(CHUNK_HEADER_BYTES..).unwrap_or(&[]));
    digest.finalize()
}

/// Seals chunk `chunk` holding `header.records` records: computes the CRC, writes the header
/// with it, and returns the header.
pub fn seal(chunk: &mut [u8; CHUNK_BYTES], mut header: ChunkHeader) -> ChunkHeader {
    header.crc = 0;
    header.write(chunk);
    header.crc = chunk_crc(&chunk[..header.used_bytes()]);
    header.write(chunk);
    header
}
