//! ROS stamp semantics at the node's door: a sensor that does not stamp its samples (a
//! `header.stamp` of zero twice in a row, or one value three times in a row) gets the receive
//! time instead, as
//! ROS drivers that lack a hardware clock do, with one WARN naming the topic. Without this every
//! sample after the first is a duplicate to the advisor and the node goes STALE for good.
//!
//! The replacement happens before the sample is audited, so the audit log holds the stamps the
//! advisor saw and a replay makes the same decisions. Stamps that merely go backwards now and
//! then are left alone: those are the advisor's out-of-order rejections.

use crate::msgs::{FluidPressure, Time};

/// Identical consecutive stamps that mark a sensor whose stamp is frozen (the first of them is
/// a genuine sample; a single repeat is an ordinary duplicate).
pub const FROZEN_STAMP_RUN: u32 = 3;

/// Consecutive zero stamps that mark a sensor that does not stamp: one alone is a glitch before
/// genuine stamps (left to the advisor, which restarts its forecaster past it), since a receive
/// time given to it could be later than the sensor's next genuine stamps.
pub const ZERO_STAMP_RUN: u32 = 2;

/// The receive-time fallback for one input topic.
#[derive(Debug, Clone)]
pub struct ReceiveTimeFallback {
    topic: String,
    /// The last raw stamp and how many samples in a row carried it.
    last_raw: Option<(Time, u32)>,
    /// The stamp frozen on (zero once a zero stamp was seen).
    frozen: Option<Time>,
    /// The last stamp handed out, so replacements strictly increase.
    last_given: Option<Time>,
    warned: bool,
    /// Samples restamped so far.
    pub restamped: u64,
}

fn ns(t: Time) -> i64 {
    t.sec as i64 * 1_000_000_000 + t.nanosec as i64
}

fn from_ns(v: i64) -> Time {
    Time {
        sec: i32::try_from(v.div_euclid(1_000_000_000)).unwrap_or(i32::MAX),
        nanosec: v.rem_euclid(1_000_000_000) as u32,
    }
}

impl ReceiveTimeFallback {
    pub fn new(topic: &str) -> ReceiveTimeFallback {
        ReceiveTimeFallback {
            topic: topic.to_string(),
            last_raw: None,
            frozen: None,
            last_given: None,
            warned: false,
            restamped: 0,
        }
    }

    /// The sample as the advisor should see it, received at `wall`, and the WARN to log the
    /// first time the fallback engages.
    pub fn apply(
        &mut self,
        mut sample: FluidPressure,
        wall: Time,
    ) -> (FluidPressure, Option<String>) {
        let raw = sample.header.stamp;
        let run = match self.last_raw {
            Some((t, n)) if t == raw => n + 1,
            _ => 1,
        };
        self.last_raw = Some((raw, run));
        let zero = raw == Time::default();
        if (zero && run >= ZERO_STAMP_RUN) || run >= FROZEN_STAMP_RUN {
            self.frozen = Some(raw);
        }
        if self.frozen != Some(raw) {
            self.last_given = Some(raw);
            return (sample, None);
        }
        let floor = self.last_given.map_or(i64::MIN, |t| ns(t) + 1);
        let given = from_ns(ns(wall).max(floor));
        self.last_given = Some(given);
        sample.header.stamp = given;
        self.restamped += 1;
        let notice = (!self.warned).then(|| {
            self.warned = true;
            format!(
                "{}: the sensor does not stamp its samples (header.stamp {}.{:09} s{}): using the \
                 receive time instead",
                self.topic,
                raw.sec,
                raw.nanosec,
                if zero && run <= ZERO_STAMP_RUN {
                    String::new()
                } else {
                    format!(", {run} samples in a row")
                }
            )
        });
        (sample, notice)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::Header;

    fn at(stamp: Time) -> FluidPressure {
        FluidPressure {
            header: Header {
                stamp,
                frame_id: String::new(),
            },
            fluid_pressure: 1.0e5,
            variance: 0.0,
        }
    }

    #[test]
    fn zero_and_frozen_stamps_take_the_receive_time_with_one_notice() {
        let mut f = ReceiveTimeFallback::new("/p");
        let wall = |k: i64| from_ns(1_700_000_000_000_000_000 + k);
        let (s, n) = f.apply(at(Time::default()), wall(9));
        assert_eq!(
            s.header.stamp,
            Time::default(),
            "one zero stamp is a glitch"
        );
        assert!(n.is_none());
        let (s, n) = f.apply(at(Time::default()), wall(10));
        assert_eq!(s.header.stamp, wall(10));
        assert!(n.unwrap().contains("/p"));
        // The same receive time twice still gives increasing stamps, and no second notice.
        let (s, n) = f.apply(at(Time::default()), wall(10));
        assert_eq!(s.header.stamp, wall(11));
        assert!(n.is_none());
        assert_eq!(f.restamped, 2);

        let mut f = ReceiveTimeFallback::new("/q");
        let t = Time { sec: 5, nanosec: 0 };
        assert_eq!(f.apply(at(t), wall(0)).0.header.stamp, t);
        assert_eq!(
            f.apply(at(t), wall(1)).0.header.stamp,
            t,
            "one duplicate is left alone"
        );
        let (s, n) = f.apply(at(t), wall(2));
        assert_eq!(s.header.stamp, wall(2));
        assert!(n.unwrap().contains("3 samples in a row"));
        // A genuine stamp again passes through.
        let later = from_ns(ns(wall(2)) + 5);
        assert_eq!(f.apply(at(later), wall(3)).0.header.stamp, later);
    }

    #[test]
    fn stamps_that_go_backwards_once_are_left_to_the_advisor() {
        let mut f = ReceiveTimeFallback::new("/p");
        let t = |s: i32| Time { sec: s, nanosec: 0 };
        for s in [10, 11, 9, 12] {
            assert_eq!(f.apply(at(t(s)), t(100)).0.header.stamp, t(s));
        }
        assert_eq!(f.restamped, 0);
    }
}
