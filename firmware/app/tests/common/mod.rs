//! What the horde test files share: a thread with a large stack, and the synthetic stream's
//! ranges and sensors as the robot's types.

use critter_app::calibration::SensorRanges;
use critter_learn::horde::SensorRange;
use critter_protocol::sensors::SENSOR_COUNT;

/// Runs `f` on a thread with a large stack: a slot is built on the stack before it is cloned.
pub fn with_big_stack<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    std::thread::Builder::new()
        .stack_size(64 << 20)
        .spawn(f)
        .unwrap()
        .join()
        .unwrap()
}

/// Calibrated ranges as the robot holds them.
pub fn calibration(ranges: &[SensorRange; SENSOR_COUNT]) -> SensorRanges {
    let mut out = SensorRanges::FULL;
    for (s, r) in ranges.iter().enumerate() {
        out.min[s] = r.min as i16;
        out.max[s] = r.max as i16;
    }
    out
}

/// Raw readings as the robot bus carries them.
pub fn narrow(s: &[i32; SENSOR_COUNT]) -> [i16; SENSOR_COUNT] {
    s.map(|v| v as i16)
}
