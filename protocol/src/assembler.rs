//! Collects the sensor node's 16 sample frames and its TickMarker into one 46-sensor sample.
//!
//! The sensor node sends frames 0..16 of sample n, each tagged with the low byte of n, then the
//! TickMarker carrying n in full. A sample is complete when all 16 frames with that low byte came
//! in before the marker. Anything else is a typed [`AssemblyError`]: the firmware counts it and
//! treats the tick as a bus fault rather than learning from a half-updated sample.

use crate::bus::{
    BusFrame, SensorSample, TickMarker, SAMPLE_FRAME_COUNT, SENSORS_PER_SAMPLE_FRAME,
};
use crate::sensors::SENSOR_COUNT;

/// One complete 10 ms sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sample {
    /// The full sample counter from the TickMarker (the tick number).
    pub counter: u32,
    /// TickMarker flags.
    pub flags: u8,
    /// All 46 raw sensors in canonical order.
    pub sensors: [i16; SENSOR_COUNT],
}

/// Why a sample could not be assembled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AssemblyError {
    /// The TickMarker came but some sample frames did not; `missing` has bit k set for frame k.
    MissingFrames {
        /// Sample counter of the marker.
        counter: u32,
        /// Bit k set: frame k was not received.
        missing: u16,
    },
    /// A frame's counter byte differs from the sample being collected (a lost TickMarker, or
    /// frames from two samples interleaved). The partial sample was dropped and collection
    /// restarted with this frame.
    CounterMismatch {
        /// Low counter byte being collected (or the marker's low byte).
        expected: u8,
        /// Low counter byte received.
        got: u8,
        /// Frame index (16 stands for the TickMarker).
        frame: u8,
    },
    /// The same sample frame arrived twice for one sample; the later copy replaced the first.
    DuplicateFrame {
        /// Frame index.
        frame: u8,
        /// Low counter byte.
        counter: u8,
    },
    /// The TickMarker announces a frame count other than 16: the sensor node speaks another
    /// layout; update it or this firmware.
    WrongFrameCount {
        /// Sample counter of the marker.
        counter: u32,
        /// The announced frame count.
        frame_count: u8,
    },
}

impl core::fmt::Display for AssemblyError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            AssemblyError::MissingFrames { counter, missing } => {
                write!(f, "sample {counter}: sample frames missing (bit k = frame k): {missing:#06x}")
            }
            AssemblyError::CounterMismatch { expected, got, frame } => write!(
                f,
                "sample frame {frame} has counter byte {got}, expected {expected}; a TickMarker was lost or samples interleave"
            ),
            AssemblyError::DuplicateFrame { frame, counter } => {
                write!(f, "sample frame {frame} received twice for counter byte {counter}")
            }
            AssemblyError::WrongFrameCount { counter, frame_count } => write!(
                f,
                "sample {counter}: TickMarker announces {frame_count} frames, this layout has 16; sensor node and firmware disagree on critter.dbc"
            ),
        }
    }
}

/// The sample assembler. Fixed size, no heap.
#[derive(Clone, Debug)]
pub struct SampleAssembler {
    sensors: [i16; SENSOR_COUNT],
    received: u16,
    counter_low: u8,
}

impl Default for SampleAssembler {
    fn default() -> Self {
        Self::new()
    }
}

const ALL_FRAMES: u16 = ((1u32 << SAMPLE_FRAME_COUNT) - 1) as u16;

impl SampleAssembler {
    /// An empty assembler.
    pub const fn new() -> Self {
        Self {
            sensors: [0; SENSOR_COUNT],
            received: 0,
            counter_low: 0,
        }
    }

    /// Frames received so far for the sample being collected (bit k = frame k).
    pub fn received_mask(&self) -> u16 {
        self.received
    }

    /// Take one sample frame.
    pub fn push_sample(&mut self, frame: &SensorSample) -> Result<(), AssemblyError> {
        let k = usize::from(frame.frame);
        if k >= SAMPLE_FRAME_COUNT {
            // The decoder never produces this; a hand-built frame is ignored rather than panicking.
            return Ok(());
        }
        let mut result = Ok(());
        if self.received == 0 {
            self.counter_low = frame.counter;
        } else if frame.counter != self.counter_low {
            result = Err(AssemblyError::CounterMismatch {
                expected: self.counter_low,
                got: frame.counter,
                frame: frame.frame,
            });
            self.received = 0;
            self.counter_low = frame.counter;
        } else if self.received & (1 << k) != 0 {
            result = Err(AssemblyError::DuplicateFrame {
                frame: frame.frame,
                counter: frame.counter,
            });
        }
        let first = frame.first_sensor();
        let n = frame.sensor_count();
        let slots = &mut self.sensors[first..first + n];
        match <&mut [i16; SENSORS_PER_SAMPLE_FRAME]>::try_from(&mut *slots) {
            // A full frame's three values as one fixed-size move, not a call to memcpy.
            Ok(slots) => *slots = frame.values,
            Err(_) => slots.copy_from_slice(&frame.values[..n]),
        }
        self.received |= 1 << k;
        result
    }

    /// Take the TickMarker: the complete sample, or why there is none. Either way the assembler
    /// starts the next sample empty.
    pub fn push_marker(&mut self, marker: &TickMarker) -> Result<Sample, AssemblyError> {
        let received = core::mem::take(&mut self.received);
        if usize::from(marker.frame_count) != SAMPLE_FRAME_COUNT {
            return Err(AssemblyError::WrongFrameCount {
                counter: marker.sample_counter,
                frame_count: marker.frame_count,
            });
        }
        let low = marker.sample_counter as u8;
        if received != 0 && self.counter_low != low {
            return Err(AssemblyError::CounterMismatch {
                expected: low,
                got: self.counter_low,
                frame: SAMPLE_FRAME_COUNT as u8,
            });
        }
        if received != ALL_FRAMES {
            return Err(AssemblyError::MissingFrames {
                counter: marker.sample_counter,
                missing: !received & ALL_FRAMES,
            });
        }
        Ok(Sample {
            counter: marker.sample_counter,
            flags: marker.flags,
            sensors: self.sensors,
        })
    }

    /// Take any robot-bus frame: `Ok(Some(sample))` on a complete TickMarker, `Ok(None)` for a
    /// sample frame or a frame that is not the sensor node's.
    pub fn push(&mut self, frame: &BusFrame) -> Result<Option<Sample>, AssemblyError> {
        match frame {
            BusFrame::SensorSample(s) => self.push_sample(s).map(|()| None),
            BusFrame::TickMarker(m) => self.push_marker(m).map(Some),
            BusFrame::WheelCommand(_) | BusFrame::MotorStatus(_) => Ok(None),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensors(seed: i16) -> [i16; SENSOR_COUNT] {
        let mut s = [0i16; SENSOR_COUNT];
        for (i, v) in s.iter_mut().enumerate() {
            *v = seed.wrapping_mul(31).wrapping_add(i as i16 * 7);
        }
        s
    }

    fn frames(counter: u32, s: &[i16; SENSOR_COUNT]) -> [SensorSample; 16] {
        core::array::from_fn(|k| SensorSample::from_sample(k as u8, counter, s).unwrap())
    }

    fn marker(counter: u32) -> TickMarker {
        TickMarker {
            sample_counter: counter,
            frame_count: 16,
            flags: 0,
        }
    }

    #[test]
    fn complete_samples_come_out_whole() {
        let mut a = SampleAssembler::new();
        for n in 250u32..260 {
            let s = sensors(n as i16);
            for f in frames(n, &s) {
                assert_eq!(a.push(&BusFrame::SensorSample(f)), Ok(None));
            }
            let sample = a.push(&BusFrame::TickMarker(marker(n))).unwrap().unwrap();
            assert_eq!(sample.counter, n);
            assert_eq!(sample.sensors, s);
        }
    }

    #[test]
    fn a_missing_frame_is_reported_with_its_index() {
        let mut a = SampleAssembler::new();
        let s = sensors(3);
        for f in frames(7, &s).iter().filter(|f| f.frame != 5) {
            a.push_sample(f).unwrap();
        }
        assert_eq!(
            a.push_marker(&marker(7)),
            Err(AssemblyError::MissingFrames {
                counter: 7,
                missing: 1 << 5
            })
        );
        // The next sample is unaffected.
        for f in frames(8, &s) {
            a.push_sample(&f).unwrap();
        }
        assert_eq!(a.push_marker(&marker(8)).unwrap().sensors, s);
    }

    #[test]
    fn a_lost_marker_shows_as_a_counter_mismatch() {
        let mut a = SampleAssembler::new();
        let s = sensors(1);
        for f in frames(9, &s) {
            a.push_sample(&f).unwrap();
        }
        let next = frames(10, &s);
        assert_eq!(
            a.push_sample(&next[0]),
            Err(AssemblyError::CounterMismatch {
                expected: 9,
                got: 10,
                frame: 0
            })
        );
        for f in &next[1..] {
            a.push_sample(f).unwrap();
        }
        assert_eq!(a.push_marker(&marker(10)).unwrap().counter, 10);
        // Frames of sample 11 ended by the marker of sample 12.
        for f in frames(11, &s) {
            a.push_sample(&f).unwrap();
        }
        assert_eq!(
            a.push_marker(&marker(12)),
            Err(AssemblyError::CounterMismatch {
                expected: 12,
                got: 11,
                frame: 16
            })
        );
    }

    #[test]
    fn duplicates_and_wrong_frame_counts_are_reported() {
        let mut a = SampleAssembler::new();
        let f = frames(1, &sensors(0));
        a.push_sample(&f[2]).unwrap();
        assert_eq!(
            a.push_sample(&f[2]),
            Err(AssemblyError::DuplicateFrame {
                frame: 2,
                counter: 1
            })
        );
        let bad = TickMarker {
            sample_counter: 1,
            frame_count: 15,
            flags: 0,
        };
        assert_eq!(
            a.push_marker(&bad),
            Err(AssemblyError::WrongFrameCount {
                counter: 1,
                frame_count: 15
            })
        );
        assert_eq!(a.received_mask(), 0);
    }
}
