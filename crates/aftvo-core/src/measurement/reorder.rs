//! A bounded reordering buffer for live measurement streams: cameras' VO outputs arrive with
//! different latencies, so a stream is only roughly in time order. Measurements are held until
//! the newest arrival is `bound` later than them and released sorted by `t`; one that arrives
//! after a later measurement was released is *late* and dropped (a fusion cannot go back), and a
//! repeat of one already seen (same camera, `t_prev` and `t`) is a *duplicate* and ignored.
//! Memory holds at most `bound` of measurements (plus the keys of the last seconds).

use super::Measurement;
use std::collections::{BTreeMap, HashMap};

/// What became of an arriving measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// Buffered (and released in order once the stream has moved `bound` past it).
    Accepted,
    /// Its `t` is before an already released measurement's, by this many µs: dropped.
    Late {
        /// How far behind the last released measurement it is, µs.
        behind_us: i64,
    },
    /// The same camera, `t_prev` and `t` as one already seen: ignored.
    Duplicate,
}

/// The buffer (see the module documentation).
#[derive(Debug, Clone)]
pub struct Reorder {
    bound_us: i64,
    held: BTreeMap<(i64, u64), Measurement>,
    seen: HashMap<(String, i64, i64), i64>,
    arrivals: u64,
    newest_us: Option<i64>,
    released_us: Option<i64>,
}

impl Reorder {
    /// A buffer that waits `bound_s` seconds (of stream time) before releasing a measurement;
    /// 0 releases at once and drops anything out of order.
    pub fn new(bound_s: f64) -> Self {
        Reorder {
            bound_us: (bound_s.max(0.0) * 1e6).round() as i64,
            held: BTreeMap::new(),
            seen: HashMap::new(),
            arrivals: 0,
            newest_us: None,
            released_us: None,
        }
    }

    /// Measurements held now.
    pub fn held(&self) -> usize {
        self.held.len()
    }

    /// Adds an arrival; returns what became of it and the measurements released (in time order).
    pub fn push(&mut self, m: Measurement) -> (Arrival, Vec<Measurement>) {
        let key = (m.camera.clone(), m.t_prev, m.t);
        if self.seen.contains_key(&key) {
            return (Arrival::Duplicate, Vec::new());
        }
        if let Some(r) = self.released_us.filter(|&r| m.t < r) {
            return (Arrival::Late { behind_us: r - m.t }, Vec::new());
        }
        self.seen.insert(key, m.t);
        let newest = self.newest_us.map_or(m.t, |n| n.max(m.t));
        self.newest_us = Some(newest);
        self.held.insert((m.t, self.arrivals), m);
        self.arrivals += 1;
        let out = self.release(newest - self.bound_us);
        // Keys older than anything that can still arrive without being late are not needed.
        if self.seen.len() > 4 * self.held.len() + 1024
            && let Some(r) = self.released_us
        {
            self.seen.retain(|_, t| *t >= r);
        }
        (Arrival::Accepted, out)
    }

    /// Releases everything held (the end of the stream).
    pub fn finish(&mut self) -> Vec<Measurement> {
        self.release(i64::MAX)
    }

    fn release(&mut self, up_to_us: i64) -> Vec<Measurement> {
        let mut out = Vec::new();
        while let Some(entry) = self.held.first_entry() {
            if entry.key().0 > up_to_us {
                break;
            }
            let m = entry.remove();
            self.released_us = Some(m.t);
            out.push(m);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measurement::Component;

    fn m(camera: &str, t_ms: i64) -> Measurement {
        Measurement {
            camera: camera.into(),
            t_prev: (t_ms - 80) * 1000,
            t: t_ms * 1000,
            mixture: vec![Component {
                w: 1.0,
                mu: [0.0; 6],
                sigma: [0.1; 6],
            }],
            truth: None,
        }
    }

    fn times(ms: &[Measurement]) -> Vec<i64> {
        ms.iter().map(|m| m.t / 1000).collect()
    }

    #[test]
    fn late_within_the_bound_is_placed_later_beyond_it_is_dropped() {
        let mut r = Reorder::new(0.1);
        let mut out = Vec::new();
        for (cam, t) in [
            ("A", 1000),
            ("B", 1050),
            ("A", 1080),
            ("C", 1020),
            ("A", 1160),
        ] {
            let (a, rel) = r.push(m(cam, t));
            assert_eq!(a, Arrival::Accepted, "{cam} {t}");
            out.extend(rel);
        }
        assert_eq!(times(&out), vec![1000, 1020, 1050]);
        // 1010 is before the released 1050: late by 40 ms.
        let (a, rel) = r.push(m("D", 1010));
        assert_eq!(a, Arrival::Late { behind_us: 40_000 });
        assert!(rel.is_empty());
        // A repeat is ignored, whether still held or already released.
        assert_eq!(r.push(m("A", 1080)).0, Arrival::Duplicate);
        assert_eq!(r.push(m("B", 1050)).0, Arrival::Duplicate);
        out.extend(r.finish());
        assert_eq!(times(&out), vec![1000, 1020, 1050, 1080, 1160]);
        assert_eq!(r.held(), 0);
    }

    #[test]
    fn bound_zero_passes_an_ordered_stream_through_at_once() {
        let mut r = Reorder::new(0.0);
        for t in [10, 20, 20, 30] {
            let (a, rel) = r.push(m(if t == 20 { "B" } else { "A" }, t));
            if a == Arrival::Accepted {
                assert_eq!(times(&rel), vec![t]);
            }
        }
        assert!(matches!(r.push(m("C", 25)).0, Arrival::Late { .. }));
    }

    #[test]
    fn memory_stays_bounded_over_a_long_stream() {
        let mut r = Reorder::new(0.2);
        for i in 0..200_000 {
            let _ = r.push(m("A", 1000 + i * 10));
        }
        assert!(r.held() <= 21, "{}", r.held());
        assert!(r.seen.len() < 5000, "{}", r.seen.len());
    }
}
