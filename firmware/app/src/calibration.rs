//! Calibration (thesis §5.2.8): each action is run for a set time while every sensor's range is
//! recorded. The ranges normalize the rewards and bound the tile coder.

use critter_protocol::sensors::SENSOR_COUNT;

use crate::bank::MAX_ACTIONS;

/// The observed range of every raw sensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SensorRanges {
    pub min: [i16; SENSOR_COUNT],
    pub max: [i16; SENSOR_COUNT],
}

impl SensorRanges {
    /// The full i16 range for every sensor: what the robot uses before any calibration.
    pub const FULL: Self = Self {
        min: [i16::MIN; SENSOR_COUNT],
        max: [i16::MAX; SENSOR_COUNT],
    };

    /// An empty range (min > max) that the first sample replaces.
    const EMPTY: Self = Self {
        min: [i16::MAX; SENSOR_COUNT],
        max: [i16::MIN; SENSOR_COUNT],
    };

    fn include(&mut self, sample: &[i16; SENSOR_COUNT]) {
        for (i, &x) in sample.iter().enumerate() {
            self.min[i] = self.min[i].min(x);
            self.max[i] = self.max[i].max(x);
        }
    }

    /// Ranges must have min <= max for every sensor; a constant sensor (min == max) is
    /// allowed and normalizes to 0.
    pub fn is_valid(&self) -> bool {
        self.min
            .iter()
            .zip(self.max.iter())
            .all(|(lo, hi)| lo <= hi)
    }
}

/// Calibration in progress: which action runs, for how many more ticks, and the ranges so far.
#[derive(Clone, Debug)]
pub struct Calibration {
    ticks_per_action: u32,
    /// The actions in the order they run ([`crate::robot::ActionSet::calibration_order`]).
    order: [u8; MAX_ACTIONS],
    n_actions: u8,
    /// Position in `order` of the running action.
    step: u8,
    ticks_in_action: u32,
    ranges: SensorRanges,
    samples: u32,
}

impl Calibration {
    /// Runs the actions of `order` (at most [`MAX_ACTIONS`]; an empty order runs action 0)
    /// one after the other, each for `ticks_per_action` sensor ticks (500 = 5 s).
    pub fn new(order: &[u8], ticks_per_action: u32) -> Self {
        let mut actions = [0u8; MAX_ACTIONS];
        let n = order.len().clamp(1, MAX_ACTIONS);
        for (slot, &a) in actions.iter_mut().zip(order) {
            *slot = a;
        }
        Self {
            ticks_per_action: ticks_per_action.max(1),
            order: actions,
            n_actions: n as u8,
            step: 0,
            ticks_in_action: 0,
            ranges: SensorRanges::EMPTY,
            samples: 0,
        }
    }

    /// The action to command on this tick.
    pub fn action(&self) -> u8 {
        self.order[usize::from(self.step)]
    }

    /// Total ticks the routine takes.
    pub fn total_ticks(&self) -> u32 {
        self.ticks_per_action * u32::from(self.n_actions)
    }

    /// Ticks done so far.
    pub fn ticks_done(&self) -> u32 {
        u32::from(self.step) * self.ticks_per_action + self.ticks_in_action
    }

    /// Records one sample; returns the finished ranges after the last action's last tick.
    pub fn on_sample(&mut self, sample: &[i16; SENSOR_COUNT]) -> Option<SensorRanges> {
        self.ranges.include(sample);
        self.samples += 1;
        self.ticks_in_action += 1;
        if self.ticks_in_action >= self.ticks_per_action {
            self.ticks_in_action = 0;
            if self.step + 1 >= self.n_actions {
                return Some(self.ranges);
            }
            self.step += 1;
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_min_and_max_over_every_action() {
        let mut cal = Calibration::new(&[0, 1, 2], 500);
        assert_eq!(cal.total_ticks(), 1500);
        let mut done = None;
        let mut actions = [0u32; 3];
        for t in 0..1500i32 {
            actions[cal.action() as usize] += 1;
            let mut s = [0i16; SENSOR_COUNT];
            // Sensor 13 (MagX) sweeps -700..=799, sensor 16 is constant.
            s[13] = (t - 700) as i16;
            s[16] = 42;
            s[0] = if t == 900 { -30 } else { 5 };
            assert!(done.is_none(), "finished early at tick {t}");
            done = cal.on_sample(&s);
        }
        assert_eq!(actions, [500, 500, 500], "each action ran for 5 s");
        let r = done.expect("finished after 1500 ticks");
        assert_eq!((r.min[13], r.max[13]), (-700, 799));
        assert_eq!((r.min[16], r.max[16]), (42, 42));
        assert_eq!((r.min[0], r.max[0]), (-30, 5));
        assert!(r.is_valid());
    }

    #[test]
    fn inverted_ranges_are_invalid() {
        let mut r = SensorRanges::FULL;
        assert!(r.is_valid());
        r.min[3] = 10;
        r.max[3] = 9;
        assert!(!r.is_valid());
    }
}
