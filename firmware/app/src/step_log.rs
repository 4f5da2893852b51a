//! The step log's ring: per decision one record of the protocol's step-log format
//! (`critter_protocol::step_log`: the tick, all 46 raw sensors, the action, its behaviour
//! probability and flags), kept in chunks in a memory region of its own (external PSRAM or
//! flash on a real board). The format (chunk header, record layout, CRC) is defined there,
//! once for the robot and the host; this module keeps the ring and its bookkeeping.
//!
//! When the ring is full the oldest chunk is overwritten and counted, so a reader sees the
//! loss (`overwritten_chunks`, and sequence numbers below `first_seq`), never a silent gap.

use critter_protocol::sensors::SENSOR_COUNT;
pub use critter_protocol::step_log::flag::{
    EPISODE_START as FLAG_EPISODE_START, EVALUATING as FLAG_EVALUATING, FAULTED as FLAG_FAULTED,
    LEARNED as FLAG_LEARNED,
};
pub use critter_protocol::step_log::{
    chunk_crc, CHUNK_BYTES, CHUNK_HEADER_BYTES, RECORDS_PER_CHUNK, RECORD_BYTES,
};
use critter_protocol::step_log::{seal, ChunkHeader, Record};

/// Why a chunk cannot be served.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogReadError {
    /// The chunk was overwritten when the ring filled: pull faster or pull a larger range.
    Overwritten,
    /// The chunk does not exist yet (at or past `next_seq`).
    NotYetWritten,
    /// The stored bytes no longer match their CRC (the log memory is faulty).
    Corrupt,
}

/// What a reader needs to plan a pull.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LogInfo {
    pub epoch: u16,
    /// Oldest chunk still held.
    pub first_seq: u32,
    /// One past the newest closed chunk.
    pub next_seq: u32,
    /// Chunks lost to the ring filling up, in this epoch.
    pub overwritten_chunks: u32,
    /// Records appended in this epoch, closed or not.
    pub records: u32,
    pub record_len: u8,
    pub capacity_chunks: u32,
}

/// The ring of chunks over a borrowed memory region.
pub struct StepLog<'a> {
    slots: &'a mut [[u8; CHUNK_BYTES]],
    epoch: u16,
    /// Sequence number of the open (being filled) chunk.
    open_seq: u32,
    open_records: u8,
    first_seq: u32,
    overwritten_chunks: u32,
    records: u32,
}

impl<'a> StepLog<'a> {
    /// A log over `storage` (its length rounded down to whole chunks), empty, epoch 0.
    pub fn new(storage: &'a mut [u8]) -> Self {
        let (slots, _) = storage.as_chunks_mut::<CHUNK_BYTES>();
        let mut log = Self {
            slots,
            epoch: 0,
            open_seq: 0,
            open_records: 0,
            first_seq: 0,
            overwritten_chunks: 0,
            records: 0,
        };
        log.start_epoch(0);
        log
    }

    /// Empties the log and starts `epoch`.
    pub fn start_epoch(&mut self, epoch: u16) {
        self.epoch = epoch;
        self.open_seq = 0;
        self.open_records = 0;
        self.first_seq = 0;
        self.overwritten_chunks = 0;
        self.records = 0;
    }

    pub fn epoch(&self) -> u16 {
        self.epoch
    }

    fn capacity_chunks(&self) -> u32 {
        self.slots.len().min(u32::MAX as usize) as u32
    }

    pub fn info(&self) -> LogInfo {
        LogInfo {
            epoch: self.epoch,
            first_seq: self.first_seq,
            next_seq: self.open_seq,
            overwritten_chunks: self.overwritten_chunks,
            records: self.records,
            record_len: RECORD_BYTES as u8,
            capacity_chunks: self.capacity_chunks(),
        }
    }

    /// The slot of chunk `seq`; `None` only for a log without memory.
    fn slot(&mut self, seq: u32) -> Option<&mut [u8; CHUNK_BYTES]> {
        let n = self.capacity_chunks();
        if n == 0 {
            return None;
        }
        self.slots.get_mut((seq % n) as usize)
    }

    /// Appends one decision: `tick, action, flags, mu_q15` and all raw `sensors` of the tick.
    pub fn append(
        &mut self,
        tick: u32,
        action: u8,
        flags: u8,
        mu_q15: u16,
        sensors: &[i16; SENSOR_COUNT],
    ) {
        if self.capacity_chunks() == 0 {
            self.overwritten_chunks = self.overwritten_chunks.saturating_add(1);
            return;
        }
        if self.open_records == 0 {
            // Opening the slot of `open_seq`: whatever it held (seq - capacity) is lost now.
            if self.open_seq >= self.capacity_chunks() + self.first_seq {
                self.first_seq += 1;
                self.overwritten_chunks += 1;
            }
        }
        let index = usize::from(self.open_records);
        let header = ChunkHeader {
            seq: self.open_seq,
            epoch: self.epoch,
            records: self.open_records + 1,
            first_decision: self.records - u32::from(self.open_records),
            crc: 0,
        };
        let record = Record {
            tick,
            action,
            flags,
            mu_q15,
            sensors: *sensors,
        };
        if let Some(chunk) = self.slot(header.seq) {
            record.write(chunk, index);
            header.write(chunk);
        }
        self.open_records = header.records;
        self.records = self.records.wrapping_add(1);
        if usize::from(self.open_records) >= RECORDS_PER_CHUNK {
            self.close_open_chunk();
        }
    }

    /// Seals the open chunk (writes its CRC) so it can be served; a no-op when it is empty.
    pub fn close_open_chunk(&mut self) {
        if self.open_records == 0 {
            return;
        }
        let header = ChunkHeader {
            seq: self.open_seq,
            epoch: self.epoch,
            records: self.open_records,
            first_decision: self.records - u32::from(self.open_records),
            crc: 0,
        };
        if let Some(chunk) = self.slot(header.seq) {
            seal(chunk, header);
        }
        self.open_seq += 1;
        self.open_records = 0;
    }

    /// The sealed chunk `seq` (header and records), CRC-checked.
    pub fn read_chunk(&mut self, seq: u32) -> Result<&[u8], LogReadError> {
        if seq >= self.open_seq {
            return Err(LogReadError::NotYetWritten);
        }
        if seq < self.first_seq {
            return Err(LogReadError::Overwritten);
        }
        let chunk = self.slot(seq).ok_or(LogReadError::NotYetWritten)?;
        match ChunkHeader::read(chunk) {
            Ok(h) if h.seq == seq => Ok(&chunk[..h.used_bytes()]),
            _ => Err(LogReadError::Corrupt),
        }
    }
}

impl StepLog<'_> {
    /// The log as a byte stream of whole chunk slots: byte `offset` is byte
    /// `offset % CHUNK_BYTES` of chunk `offset / CHUNK_BYTES`, the unused tail of a chunk reads
    /// as 0. Copies at most up to the end of that chunk; returns the bytes copied. The chunk is
    /// CRC-checked first.
    pub fn read_bytes(&mut self, offset: u32, out: &mut [u8]) -> Result<usize, LogReadError> {
        let seq = offset / CHUNK_BYTES as u32;
        let within = (offset % CHUNK_BYTES as u32) as usize;
        let chunk = self.read_chunk(seq)?;
        let n = out.len().min(CHUNK_BYTES - within);
        for (i, o) in out[..n].iter_mut().enumerate() {
            *o = chunk.get(within + i).copied().unwrap_or(0);
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;
    use std::vec::Vec;

    fn records(chunk: &[u8]) -> Vec<Record> {
        let h = ChunkHeader::read(chunk).expect("a valid chunk");
        (0..usize::from(h.records))
            .map(|i| Record::read(chunk, &h, i).unwrap())
            .collect()
    }

    fn ticks(chunk: &[u8]) -> Vec<u32> {
        records(chunk).iter().map(|r| r.tick).collect()
    }

    fn sensors(fill: i16) -> [i16; SENSOR_COUNT] {
        core::array::from_fn(|i| fill.wrapping_add(i as i16))
    }

    #[test]
    fn records_round_trip_with_crc_and_hold_every_sensor() {
        let mut mem = vec![0u8; 4 * CHUNK_BYTES];
        let mut log = StepLog::new(&mut mem);
        assert_eq!(log.info().record_len as usize, 8 + 2 * SENSOR_COUNT);
        log.append(10, 2, FLAG_EPISODE_START, 5461, &sensors(-3));
        log.append(20, 1, FLAG_LEARNED | (2 << 4), 21845, &sensors(100));
        assert_eq!(log.read_chunk(0), Err(LogReadError::NotYetWritten));
        log.close_open_chunk();
        let chunk = log.read_chunk(0).expect("sealed");
        assert_eq!(chunk.len(), CHUNK_HEADER_BYTES + 2 * RECORD_BYTES);
        let r = records(chunk);
        assert_eq!(
            (r[0].tick, r[0].action, r[0].flags),
            (10, 2, FLAG_EPISODE_START)
        );
        assert_eq!(r[0].mu_q15, 5461);
        assert_eq!(r[0].sensors, sensors(-3));
        assert_eq!(
            r[1].sensors[SENSOR_COUNT - 1],
            100 + SENSOR_COUNT as i16 - 1
        );
        assert_eq!(r[1].last_action(), 2);
    }

    #[test]
    fn wraparound_counts_every_overwritten_chunk_and_keeps_sequence() {
        let mut mem = vec![0u8; 4 * CHUNK_BYTES];
        let mut log = StepLog::new(&mut mem);
        let per_chunk = RECORDS_PER_CHUNK;
        let total = per_chunk * 10 + 3; // 10 full chunks and an open one
        for t in 0..total as u32 {
            log.append(t, 0, 0, 0, &sensors(t as i16));
        }
        let info = log.info();
        assert_eq!(info.next_seq, 10);
        // The open chunk (seq 10) took slot 2 as well: seqs 7, 8, 9 are left sealed.
        assert_eq!(info.first_seq, 7);
        assert_eq!(info.overwritten_chunks, 7);
        assert_eq!(info.records, total as u32);
        assert_eq!(log.read_chunk(6), Err(LogReadError::Overwritten));
        for seq in 7..10u32 {
            let chunk = log.read_chunk(seq).expect("held");
            let first = seq * per_chunk as u32;
            let expect: Vec<u32> = (first..first + per_chunk as u32).collect();
            assert_eq!(ticks(chunk), expect, "chunk {seq}");
            assert_eq!(ChunkHeader::read(chunk).unwrap().first_decision, first);
        }
        log.close_open_chunk();
        let last = total as u32 - 3;
        assert_eq!(
            ticks(log.read_chunk(10).unwrap()),
            [last, last + 1, last + 2]
        );
        // Sequence numbers and decision indices run on: nothing lost silently.
        let held: u32 = (7..11)
            .map(|s| ticks(log.read_chunk(s).unwrap()).len() as u32)
            .sum();
        let lost = log.info().overwritten_chunks * per_chunk as u32;
        assert_eq!(held + lost, total as u32);
    }

    #[test]
    fn corrupted_memory_is_reported_not_served() {
        let mut mem = vec![0u8; 2 * CHUNK_BYTES];
        {
            let mut log = StepLog::new(&mut mem);
            log.append(1, 0, 0, 0, &sensors(1));
            log.close_open_chunk();
        }
        mem[CHUNK_HEADER_BYTES + 9] ^= 0x40;
        // Rebuild the bookkeeping over the flipped memory.
        let mut log = StepLog::new(&mut mem);
        log.open_seq = 1;
        assert_eq!(log.read_chunk(0), Err(LogReadError::Corrupt));
    }

    #[test]
    fn byte_view_serves_whole_chunks_with_zero_tails() {
        let mut mem = vec![0xAAu8; 3 * CHUNK_BYTES];
        let mut log = StepLog::new(&mut mem);
        let n = RECORDS_PER_CHUNK as u32 + 5;
        for t in 0..n {
            log.append(t, 1, 0, 0, &sensors(t as i16));
        }
        log.close_open_chunk();
        let mut whole = Vec::new();
        let mut offset = 0u32;
        while offset < 2 * CHUNK_BYTES as u32 {
            let mut buf = [0u8; 128];
            let n = log.read_bytes(offset, &mut buf).unwrap();
            whole.extend_from_slice(&buf[..n]);
            offset += n as u32;
        }
        assert_eq!(whole.len(), 2 * CHUNK_BYTES);
        let (first, second) = whole.split_at(CHUNK_BYTES);
        assert_eq!(ticks(first).len(), RECORDS_PER_CHUNK);
        assert_eq!(ticks(second), [10, 11, 12, 13, 14]);
        assert!(second[CHUNK_HEADER_BYTES + 5 * RECORD_BYTES..]
            .iter()
            .all(|b| *b == 0));
        let mut buf = [0u8; 16];
        assert_eq!(
            log.read_bytes(2 * CHUNK_BYTES as u32, &mut buf),
            Err(LogReadError::NotYetWritten)
        );
    }

    #[test]
    fn new_epoch_empties_the_log() {
        let mut mem = vec![0u8; 2 * CHUNK_BYTES];
        let mut log = StepLog::new(&mut mem);
        log.append(1, 0, 0, 0, &sensors(0));
        log.close_open_chunk();
        log.start_epoch(3);
        let info = log.info();
        assert_eq!((info.epoch, info.next_seq, info.records), (3, 0, 0));
        assert_eq!(log.read_chunk(0), Err(LogReadError::NotYetWritten));
    }
}
