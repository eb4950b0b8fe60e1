//! Scripted goals: a regulation scenario's `[[goals]]`, the poses it is sent to at given plant
//! times.
//!
//! The regulation laws regulate to the origin of a goal frame (SPEC §1.1); a new goal is a new
//! frame. A [`GoalSchedule`] says, from the plant's time alone, which goal is in force, so the
//! offline simulator and the real-time control cycle switch at the very same sample: both call
//! [`GoalSchedule::update`] with the sample's time and, on a change, measure in the new frame
//! ([`in_goal_frame`]) and restart the lift there, as an operator's goal does. Before the first
//! scripted goal the scenario's own goal, the origin, is in force. Consulting the schedule
//! allocates nothing.

use crate::angles::Pose;

/// The scenario's own goal: the origin, facing +x.
pub const ORIGIN: Pose = Pose {
    x: 0.0,
    y: 0.0,
    theta: 0.0,
};

/// A goal pose from plant time `t` on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Goal {
    pub t: f64,
    pub pose: Pose,
}

/// The goals of a run in time order, and which is in force.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GoalSchedule {
    goals: Vec<Goal>,
    /// Half a control period: a goal at `t` is in force from the first sample at `t_k ≥ t − this`,
    /// so a time typed in seconds means the sample nearest to it, whatever the rounding of t_k.
    slack: f64,
    /// The goal in force at the last [`update`](Self::update) (`None`: the origin).
    active: Option<usize>,
}

impl GoalSchedule {
    /// A schedule of `goals` (times strictly increasing; the loader checks) for a loop of
    /// period `period_s`.
    pub fn new(goals: Vec<Goal>, period_s: f64) -> Self {
        GoalSchedule {
            goals,
            slack: 0.5 * period_s,
            active: None,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.goals.is_empty()
    }

    pub fn goals(&self) -> &[Goal] {
        &self.goals
    }

    /// The index of the goal in force at plant time `t` (`None`: the origin, before the first).
    pub fn index_at(&self, t: f64) -> Option<usize> {
        let due = |g: &Goal| g.t - self.slack <= t;
        // From the goal in force last time: forward in a run, backward after a plant restart.
        let mut i = self.active;
        loop {
            let next = i.map_or(0, |i| i + 1);
            match self.goals.get(next) {
                Some(g) if due(g) => i = Some(next),
                _ => break,
            }
        }
        while let Some(j) = i {
            if due(&self.goals[j]) {
                break;
            }
            i = j.checked_sub(1);
        }
        i
    }

    /// The pose of goal `index` (`None`: the origin).
    pub fn pose(&self, index: Option<usize>) -> Pose {
        index.map_or(ORIGIN, |i| self.goals[i].pose)
    }

    /// Consults the schedule at plant time `t`: the goal to switch to, when the goal in force
    /// changed since the last call. The origin is in force before the first call.
    pub fn update(&mut self, t: f64) -> Option<Pose> {
        let now = self.index_at(t);
        if now == self.active {
            return None;
        }
        self.active = now;
        Some(self.pose(now))
    }
}

/// The pose (x, y, θ) measured in the frame of `goal`: the state a regulation law sees.
#[inline]
pub fn in_goal_frame(goal: &Pose, x: f64, y: f64, theta: f64) -> Pose {
    let (sg, cg) = goal.theta.sin_cos();
    let (dx, dy) = (x - goal.x, y - goal.y);
    Pose {
        x: cg * dx + sg * dy,
        y: -sg * dx + cg * dy,
        theta: theta - goal.theta,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t: f64, x: f64) -> Goal {
        Goal {
            t,
            pose: Pose {
                x,
                y: 0.0,
                theta: 0.0,
            },
        }
    }

    #[test]
    fn goals_come_into_force_at_the_sample_nearest_their_time_and_once() {
        let mut s = GoalSchedule::new(vec![at(1.0, 1.0), at(2.0, 2.0), at(2.0005, 3.0)], 1e-3);
        assert_eq!(s.update(0.0), None, "the origin is in force from the start");
        assert_eq!(s.update(0.9994), None);
        // 1.0 typed as a time: k · dt may land a hair below it.
        assert_eq!(s.update(0.9999999999999999).map(|p| p.x), Some(1.0));
        assert_eq!(s.update(1.001), None, "once");
        // Two goals due at one sample: the later one is in force.
        assert_eq!(s.update(2.001).map(|p| p.x), Some(3.0));
        assert_eq!(s.update(1e6), None);
        // Plant time starting again (a restarted plant): back to the origin, then again.
        assert_eq!(s.update(0.0), Some(ORIGIN));
        assert_eq!(s.update(1.5).map(|p| p.x), Some(1.0));
        assert_eq!(s.index_at(1.9), Some(0));
    }

    #[test]
    fn the_goal_frame_of_the_origin_is_the_world() {
        let p = in_goal_frame(&ORIGIN, 1.25, -3.5, 0.7);
        assert_eq!((p.x, p.y, p.theta), (1.25, -3.5, 0.7));
        let g = Pose {
            x: 1.0,
            y: 1.0,
            theta: core::f64::consts::FRAC_PI_2,
        };
        let p = in_goal_frame(&g, 1.0, 2.0, core::f64::consts::FRAC_PI_2);
        assert!((p.x - 1.0).abs() < 1e-15 && p.y.abs() < 1e-15 && p.theta == 0.0);
    }
}
