//! A trajectory sent in parts (`GoalRequest.part` of `parts`), put together on the
//! command thread: it runs only once every part has come, in order, from the same
//! client under the same goal id. A part that comes late, twice, out of order or with
//! a different count aborts the goal by name; the goal's id stays in a small fixed
//! record of dropped goals, so a client that resumes after a pause is answered with the
//! abort for every part it still sends, never with a success for a different motion.

use std::collections::{HashMap, VecDeque};
use std::hash::Hash;
use std::time::{Duration, Instant};

use api::GoalRequest;

use crate::plan::Waypoint;

/// A part-trajectory whose next part has not come for this long is dropped.
pub const PARTS_TIMEOUT: Duration = Duration::from_secs(10);
/// Dropped goals remembered (the oldest forgotten first).
pub const DROPPED_KEPT: usize = 64;

/// What became of one part.
#[derive(Debug, PartialEq)]
pub enum Offer {
    /// Taken; this many waypoints so far, the next part awaited.
    Part(usize),
    /// The last part: the whole trajectory, in order.
    Complete(Vec<Waypoint>),
    /// The goal is aborted (now or earlier): why, naming the goal and the part.
    Aborted(String),
    /// This part is refused and no goal of it was open (too many open at once).
    Refused(String),
}

/// A trajectory arriving in parts: what has come, and when the last part came.
#[derive(Debug)]
struct Partial {
    waypoints: Vec<Waypoint>,
    /// The index of the part awaited.
    next: u32,
    parts: u32,
    last: Instant,
}

/// The trajectories arriving in parts, keyed by (client, goal id).
#[derive(Debug)]
pub struct Assembly<K> {
    open: HashMap<K, Partial>,
    dropped: VecDeque<(K, String)>,
    max_open: usize,
    timeout: Duration,
}

impl<K: Eq + Hash + Clone> Assembly<K> {
    /// At most `max_open` trajectories arriving at once; `timeout` between two parts.
    pub fn new(max_open: usize, timeout: Duration) -> Self {
        Self {
            open: HashMap::new(),
            dropped: VecDeque::with_capacity(DROPPED_KEPT),
            max_open,
            timeout,
        }
    }

    /// Trajectories with parts still awaited.
    pub fn open(&self) -> usize {
        self.open.len()
    }

    fn drop_goal(&mut self, key: K, why: String) -> Offer {
        self.open.remove(&key);
        if self.dropped.len() == DROPPED_KEPT {
            self.dropped.pop_front();
        }
        self.dropped.push_back((key, why.clone()));
        Offer::Aborted(why)
    }

    /// Part `part` of `parts` of goal `goal` (the client's id) from `key`, with its
    /// waypoints, at `now`.
    pub fn offer(
        &mut self,
        key: K,
        goal: u64,
        part: u32,
        parts: u32,
        mut waypoints: Vec<Waypoint>,
        now: Instant,
    ) -> Offer {
        if let Some((_, why)) = self.dropped.iter().find(|(k, _)| *k == key) {
            return Offer::Aborted(format!("{why} (part {} came after)", part + 1));
        }
        let max = GoalRequest::MAX_PARTS;
        if parts == 0 || parts > max || part >= parts {
            let why = format!(
                "goal {goal}: part = {part}, parts = {parts}: parts must be 1 to {max} and part 0 to parts - 1"
            );
            return if self.open.contains_key(&key) {
                self.drop_goal(key, why)
            } else {
                Offer::Refused(why)
            };
        }
        let Some(mut so_far) = self.open.remove(&key) else {
            if part > 0 {
                return self.drop_goal(
                    key,
                    format!(
                        "goal {goal} aborted: part {} of {parts} came first, part 1 never did",
                        part + 1
                    ),
                );
            }
            if parts == 1 {
                return Offer::Complete(waypoints);
            }
            if self.open.len() >= self.max_open {
                return Offer::Refused(format!(
                    "goal {goal}: {} trajectories arriving in parts at once, at most {}",
                    self.open.len(),
                    self.max_open
                ));
            }
            let n = waypoints.len();
            self.open.insert(
                key,
                Partial {
                    waypoints,
                    next: 1,
                    parts,
                    last: now,
                },
            );
            return Offer::Part(n);
        };
        let (n, p) = (part + 1, so_far.parts);
        let why = if parts != p {
            Some(format!(
                "goal {goal} aborted: part {n} says {parts} parts, part 1 said {p}"
            ))
        } else if part < so_far.next {
            Some(format!("goal {goal} aborted: part {n} of {p} came twice"))
        } else if part > so_far.next {
            Some(format!(
                "goal {goal} aborted: part {n} of {p} came before part {}",
                so_far.next + 1
            ))
        } else if so_far.waypoints.len() + waypoints.len() > GoalRequest::MAX_WAYPOINTS {
            Some(format!(
                "goal {goal} aborted: {} waypoints by part {n}: a trajectory has at most {}",
                so_far.waypoints.len() + waypoints.len(),
                GoalRequest::MAX_WAYPOINTS
            ))
        } else {
            None
        };
        if let Some(why) = why {
            return self.drop_goal(key, why);
        }
        so_far.waypoints.append(&mut waypoints);
        if n == p {
            return Offer::Complete(so_far.waypoints);
        }
        so_far.next = n;
        so_far.last = now;
        let count = so_far.waypoints.len();
        self.open.insert(key, so_far);
        Offer::Part(count)
    }

    /// Drops, and remembers as aborted, every trajectory whose next part has not come
    /// within the timeout; their keys and reasons.
    pub fn expire(&mut self, now: Instant, goal_of: impl Fn(&K) -> u64) -> Vec<(K, String)> {
        let late: Vec<K> = self
            .open
            .iter()
            .filter(|(_, p)| now.saturating_duration_since(p.last) >= self.timeout)
            .map(|(k, _)| k.clone())
            .collect();
        late.into_iter()
            .map(|k| {
                let p = &self.open[&k];
                let why = format!(
                    "goal {} aborted: part {} of {} did not come within {} s of part {}",
                    goal_of(&k),
                    p.next + 1,
                    p.parts,
                    self.timeout.as_secs_f64(),
                    p.next
                );
                self.drop_goal(k.clone(), why.clone());
                (k, why)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn w(t: f64) -> Vec<Waypoint> {
        vec![Waypoint {
            t_s: t,
            pos: [0.0; hal::MAX_AXES],
            vel: None,
            acc: None,
        }]
    }

    fn times(o: &Offer) -> Vec<f64> {
        match o {
            Offer::Complete(w) => w.iter().map(|w| w.t_s).collect(),
            o => panic!("not complete: {o:?}"),
        }
    }

    fn aborted(o: &Offer) -> &str {
        match o {
            Offer::Aborted(why) => why,
            o => panic!("not aborted: {o:?}"),
        }
    }

    #[test]
    fn parts_in_order_complete_and_a_single_part_runs_at_once() {
        let mut a = Assembly::new(4, PARTS_TIMEOUT);
        let t = Instant::now();
        assert_eq!(times(&a.offer(1, 5, 0, 1, w(1.0), t)), [1.0]);
        assert_eq!(a.offer(1, 5, 0, 3, w(1.0), t), Offer::Part(1));
        assert_eq!(a.offer(1, 5, 1, 3, w(2.0), t), Offer::Part(2));
        assert_eq!(times(&a.offer(1, 5, 2, 3, w(3.0), t)), [1.0, 2.0, 3.0]);
        assert_eq!(a.open(), 0);
    }

    #[test]
    fn a_late_part_aborts_the_goal_and_every_part_after_is_told_so() {
        let mut a = Assembly::new(4, PARTS_TIMEOUT);
        let t = Instant::now();
        assert_eq!(a.offer(1, 5, 0, 3, w(1.0), t), Offer::Part(1));
        assert!(a.expire(t + Duration::from_secs(9), |_| 5).is_empty());
        let late = a.expire(t + PARTS_TIMEOUT, |_| 5);
        assert_eq!(late.len(), 1);
        assert!(
            late[0].1.contains("part 2 of 3 did not come within 10 s"),
            "{late:?}"
        );
        let later = t + PARTS_TIMEOUT * 2;
        assert!(aborted(&a.offer(1, 5, 1, 3, w(2.0), later)).starts_with("goal 5 aborted"));
        let last = a.offer(1, 5, 2, 3, w(3.0), later);
        assert!(aborted(&last).contains("did not come within"), "{last:?}");
    }

    #[test]
    fn a_missing_duplicated_or_out_of_order_part_aborts_the_goal_by_name() {
        let t = Instant::now();
        let mut a = Assembly::new(4, PARTS_TIMEOUT);
        let first = a.offer(1, 5, 1, 3, w(2.0), t);
        assert!(
            aborted(&first).contains("part 2 of 3 came first"),
            "{first:?}"
        );
        a.offer(2, 6, 0, 3, w(1.0), t);
        let twice = a.offer(2, 6, 0, 3, w(1.0), t);
        assert!(aborted(&twice).contains("goal 6 aborted: part 1 of 3 came twice"));
        a.offer(3, 7, 0, 3, w(1.0), t);
        let skip = a.offer(3, 7, 2, 3, w(3.0), t);
        assert!(
            aborted(&skip).contains("part 3 of 3 came before part 2"),
            "{skip:?}"
        );
        a.offer(4, 8, 0, 3, w(1.0), t);
        let count = a.offer(4, 8, 1, 2, w(2.0), t);
        assert!(
            aborted(&count).contains("says 2 parts, part 1 said 3"),
            "{count:?}"
        );
        assert_eq!(a.open(), 0);
        // Another client's goal of the same id is its own.
        assert_eq!(times(&a.offer(9, 5, 0, 1, w(1.0), t)), [1.0]);
    }

    #[test]
    fn a_malformed_part_is_refused_and_the_record_of_dropped_goals_is_bounded() {
        let t = Instant::now();
        let mut a = Assembly::new(2, PARTS_TIMEOUT);
        assert!(matches!(a.offer(1, 5, 0, 0, w(1.0), t), Offer::Refused(_)));
        assert!(matches!(a.offer(1, 5, 3, 3, w(1.0), t), Offer::Refused(_)));
        a.offer(1, 5, 0, 2, w(1.0), t);
        a.offer(2, 6, 0, 2, w(1.0), t);
        assert!(matches!(a.offer(3, 7, 0, 2, w(1.0), t), Offer::Refused(_)));
        for k in 0..(DROPPED_KEPT as u64 + 1) {
            a.offer(100 + k, k, 1, 2, w(1.0), t);
        }
        assert_eq!(a.dropped.len(), DROPPED_KEPT);
        // The oldest forgotten: its id may serve a new goal.
        assert_eq!(times(&a.offer(100, 0, 0, 1, w(1.0), t)), [1.0]);
    }
}
