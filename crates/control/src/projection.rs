//! Projection of the parameter estimates onto physical bounds (SPEC §7.3).
//!
//! The paper's adaptation laws keep the composite Lyapunov function decreasing whatever the
//! estimates do, so nothing stops an estimate from drifting without persistent excitation: over
//! hours near a goal, with measurement noise, m̂ and Î of the dynamic law wander to negative
//! values, and a negative mass estimate is a controller that can go unstable the moment the robot
//! is asked to move again. A [`Projection`] keeps each estimate inside an interval of physical
//! values:
//!
//! * the **smooth projection operator** of Pomet & Praly (1992) (Ioannou & Sun, *Robust Adaptive
//!   Control*, §4.6 and §8.5): inside the interval less a boundary layer the update is the law's
//!   own; in the layer an update that points outward is scaled down by `1 − f`, where the convex
//!   function `f` ([`ParameterBound::f`]) is 0 at the inner edge of the layer and 1 on the bound;
//!   an update that points inward is never touched. Because every estimate has its own interval
//!   and every law weights its estimation errors with a positive diagonal matrix, the operator
//!   acts on one coordinate at a time and never increases the Lyapunov function's derivative,
//!   provided the true parameter lies inside the inner set (the argument is in SPEC §7.3);
//! * a **final clamp** to the bound after each forward-Euler step: the operator keeps a
//!   continuous-time estimate inside the bounds, but a discrete step can overshoot them. The
//!   clamp moves the estimate toward an interval that contains the true value, so it only
//!   shortens the estimation error.
//!
//! Without projection a [`Projection`] with bounds only *monitors*: the estimates integrate
//! exactly as before (the same floating-point operations), and the steps spent beyond each bound
//! are counted, so a report can say that the run left its bounds.
//!
//! Each law estimates its own coordinates (the kinematic law 1/R and L/R, the actuator law R and
//! R/L), so [`ParameterBound`]s are in the law's coordinate; the scenario loader converts the
//! physical bounds a user writes into them. Nothing here allocates: a step runs in the real-time
//! cycle.

/// The share of each interval's half-width that the boundary layer takes by default
/// (`adaptation.boundary_layer`).
pub const DEFAULT_BOUNDARY_LAYER: f64 = 0.1;

/// An estimated quantity, in the coordinate the law adapts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Parameter {
    /// η1 = 1/R of the kinematic law.
    InverseWheelRadius,
    /// η2 = L/R of the kinematic law.
    AxleOverWheelRadius,
    /// m of the dynamic laws.
    Mass,
    /// I of the dynamic laws.
    Inertia,
    /// η_a1 = R of the actuator law.
    WheelRadius,
    /// η_a2 = R/L of the actuator law.
    WheelRadiusOverAxle,
}

impl Parameter {
    /// The coordinate as a name: `1/wheel_radius`, `axle_length/wheel_radius`, `mass`, ….
    pub fn name(self) -> &'static str {
        match self {
            Parameter::InverseWheelRadius => "1/wheel_radius",
            Parameter::AxleOverWheelRadius => "axle_length/wheel_radius",
            Parameter::Mass => "mass",
            Parameter::Inertia => "inertia",
            Parameter::WheelRadius => "wheel_radius",
            Parameter::WheelRadiusOverAxle => "wheel_radius/axle_length",
        }
    }

    /// The SPEC's symbol of the estimate: `1/R̂`, `L̂/R̂`, `m̂`, `Î`, `R̂`, `R̂/L̂`.
    pub fn symbol(self) -> &'static str {
        match self {
            Parameter::InverseWheelRadius => "1/R̂",
            Parameter::AxleOverWheelRadius => "L̂/R̂",
            Parameter::Mass => "m̂",
            Parameter::Inertia => "Î",
            Parameter::WheelRadius => "R̂",
            Parameter::WheelRadiusOverAxle => "R̂/L̂",
        }
    }
}

/// Which side of an interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Lower,
    Upper,
}

impl Side {
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Lower => "lower",
            Side::Upper => "upper",
        }
    }
}

/// The bounds of one estimate in its law's coordinate, `[lo, hi]`, with the boundary layer of
/// the projection inside them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParameterBound {
    pub parameter: Parameter,
    pub lo: f64,
    pub hi: f64,
    center: f64,
    /// Half-width of `[lo, hi]`.
    half: f64,
    /// Half-width of the inner set over `half`: `1 − layer`.
    inner: f64,
}

impl ParameterBound {
    /// `[lo, hi]` (finite, `lo < hi`) with a boundary layer of `layer` (in (0, 1)) of the
    /// half-width on each side. `None` for anything else.
    pub fn new(parameter: Parameter, lo: f64, hi: f64, layer: f64) -> Option<Self> {
        if !(lo.is_finite() && hi.is_finite() && lo < hi && layer > 0.0 && layer < 1.0) {
            return None;
        }
        // Halves first: the width of an extreme interval would overflow.
        let half = 0.5 * hi - 0.5 * lo;
        Some(ParameterBound {
            parameter,
            lo,
            hi,
            center: 0.5 * lo + 0.5 * hi,
            half,
            inner: 1.0 - layer,
        })
    }

    /// The inner set `[lo + layer·half, hi − layer·half]`: the true parameter must lie in it for
    /// the projection's argument (SPEC §7.3).
    pub fn inner(&self) -> (f64, f64) {
        let r = self.inner * self.half;
        (self.center - r, self.center + r)
    }

    /// The convex function of the operator: `((θ − c)² − r_in²)/(r² − r_in²)` with c the centre,
    /// r the half-width and r_in that of the inner set (computed in units of r): ≤ 0 on the
    /// inner set, in (0, 1] in the boundary layer, 1 on the bounds.
    #[inline]
    pub fn f(&self, theta: f64) -> f64 {
        let u = (theta - self.center) / self.half;
        let a = self.inner;
        (u * u - a * a) / (1.0 - a * a)
    }

    /// The projected rate of an estimate at `theta` whose law rate is `rate`, and the side the
    /// operator acted at (`None`: the rate is the law's own). An outward rate in the boundary
    /// layer is scaled by `1 − f`, and is zero on or beyond the bound.
    #[inline]
    pub fn project(&self, theta: f64, rate: f64) -> (f64, Option<Side>) {
        let outward = (theta - self.center) * rate;
        let f = self.f(theta);
        if f <= 0.0 || outward <= 0.0 {
            return (rate, None);
        }
        let side = if theta > self.center {
            Side::Upper
        } else {
            Side::Lower
        };
        ((1.0 - f).max(0.0) * rate, Some(side))
    }

    /// `theta` clamped to `[lo, hi]`, and the side it was clamped at.
    #[inline]
    pub fn clamp(&self, theta: f64) -> (f64, Option<Side>) {
        if theta < self.lo {
            (self.lo, Some(Side::Lower))
        } else if theta > self.hi {
            (self.hi, Some(Side::Upper))
        } else {
            (theta, None)
        }
    }

    /// Which bound `theta` lies beyond, if any.
    #[inline]
    pub fn outside(&self, theta: f64) -> Option<Side> {
        self.clamp(theta).1
    }
}

/// Steps each estimate of a law (in the law's order, at most 4) spent at its bounds: with
/// projection, the steps in which the operator curtailed an outward update or the clamp acted
/// (the estimate was held at the bound); without, the steps it ended beyond the bound. Plain
/// counts, `Copy`: a step hands them on without allocating; which bound each is comes from the
/// scenario (`Setup::adaptation`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OnBounds {
    pub lower: [u64; 4],
    pub upper: [u64; 4],
}

impl OnBounds {
    /// Steps estimate `i` spent at the bound on `side`.
    pub fn steps(&self, i: usize, side: Side) -> u64 {
        match side {
            Side::Lower => self.lower.get(i).copied().unwrap_or(0),
            Side::Upper => self.upper.get(i).copied().unwrap_or(0),
        }
    }
}

/// The bounds of a law's `N` estimates (in the law's order), whether they are projected or only
/// monitored, and the steps each spent at its bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection<const N: usize> {
    bounds: [Option<ParameterBound>; N],
    project: bool,
    lower_steps: [u64; N],
    upper_steps: [u64; N],
}

impl<const N: usize> Projection<N> {
    /// Bounds per estimate (`None`: that estimate is unbounded); `project` false only monitors.
    pub fn new(bounds: [Option<ParameterBound>; N], project: bool) -> Self {
        Projection {
            bounds,
            project,
            lower_steps: [0; N],
            upper_steps: [0; N],
        }
    }

    pub fn projects(&self) -> bool {
        self.project
    }

    pub fn bounds(&self) -> &[Option<ParameterBound>; N] {
        &self.bounds
    }

    /// The rates the estimates integrate: the operator applied to each law rate when projecting,
    /// the law's own rates otherwise. Continuous-time: no counting, no clamp.
    pub fn rates(&self, theta: &[f64; N], rate: &[f64; N]) -> [f64; N] {
        let mut out = *rate;
        if self.project {
            for i in 0..N {
                if let Some(b) = &self.bounds[i] {
                    out[i] = b.project(theta[i], rate[i]).0;
                }
            }
        }
        out
    }

    /// One forward-Euler step of the estimates: `θ += dt · rate`, with the rate projected and
    /// the result clamped to the bounds when projecting. Counts the steps at each bound.
    pub fn integrate(&mut self, theta: &mut [f64; N], rate: &[f64; N], dt: f64) {
        for i in 0..N {
            let Some(b) = &self.bounds[i] else {
                theta[i] += dt * rate[i];
                continue;
            };
            let side = if self.project {
                let (r, held) = b.project(theta[i], rate[i]);
                let (t, clamped) = b.clamp(theta[i] + dt * r);
                theta[i] = t;
                held.or(clamped)
            } else {
                theta[i] += dt * rate[i];
                b.outside(theta[i])
            };
            match side {
                Some(Side::Lower) => self.lower_steps[i] += 1,
                Some(Side::Upper) => self.upper_steps[i] += 1,
                None => {}
            }
        }
    }

    /// The counts so far, in the law's order (at most 4 estimates).
    pub fn on_bounds(&self) -> OnBounds {
        let mut out = OnBounds::default();
        for i in 0..N.min(4) {
            out.lower[i] = self.lower_steps[i];
            out.upper[i] = self.upper_steps[i];
        }
        out
    }

    /// Takes the counts of `other` (the estimates it describes are kept across a restart).
    pub fn keep_counts_of(&mut self, other: &Projection<N>) {
        self.lower_steps = other.lower_steps;
        self.upper_steps = other.upper_steps;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mass(lo: f64, hi: f64) -> ParameterBound {
        ParameterBound::new(Parameter::Mass, lo, hi, 0.1).unwrap()
    }

    #[test]
    fn the_operator_leaves_the_inner_set_and_inward_rates_alone() {
        let b = mass(1.0, 3.0);
        let (lo, hi) = b.inner();
        assert!(
            (lo - 1.1).abs() < 1e-15 && (hi - 2.9).abs() < 1e-15,
            "{lo} {hi}"
        );
        assert!((b.f(1.1)).abs() < 1e-12 && (b.f(2.9)).abs() < 1e-12);
        assert!((b.f(1.0) - 1.0).abs() < 1e-12 && (b.f(3.0) - 1.0).abs() < 1e-12);
        for theta in [1.5, 2.0, 2.89] {
            assert_eq!(b.project(theta, 7.0), (7.0, None));
            assert_eq!(b.project(theta, -7.0), (-7.0, None));
        }
        // In the layer: inward untouched, outward scaled by 1 − f, zero on the bound.
        assert_eq!(b.project(2.95, -1.0), (-1.0, None));
        let (r, side) = b.project(2.95, 1.0);
        assert!((r - (1.0 - b.f(2.95))).abs() < 1e-15 && r > 0.0 && r < 1.0);
        assert_eq!(side, Some(Side::Upper));
        assert_eq!(b.project(3.0, 1.0).0, 0.0);
        assert_eq!(b.project(3.5, 1.0).0, 0.0);
        assert_eq!(b.project(1.02, -1.0).1, Some(Side::Lower));
    }

    #[test]
    fn bad_intervals_are_refused() {
        for (lo, hi, layer) in [
            (1.0, 1.0, 0.1),
            (2.0, 1.0, 0.1),
            (f64::NAN, 1.0, 0.1),
            (0.0, f64::INFINITY, 0.1),
            (0.0, 1.0, 0.0),
            (0.0, 1.0, 1.0),
        ] {
            assert!(ParameterBound::new(Parameter::Mass, lo, hi, layer).is_none());
        }
    }

    #[test]
    fn a_projected_step_never_leaves_the_bounds_and_counts_its_steps() {
        let mut p = Projection::new([Some(mass(1.0, 3.0)), None], true);
        let mut theta = [2.0, 0.0];
        for _ in 0..1000 {
            // A huge outward rate overshoots in one step; the clamp holds it.
            p.integrate(&mut theta, &[-50.0, -50.0], 0.1);
            assert!((1.0..=3.0).contains(&theta[0]), "{theta:?}");
        }
        assert_eq!(theta[0], 1.0);
        assert_eq!(
            theta[1], -5000.0,
            "an unbounded estimate integrates as it is"
        );
        let c = p.on_bounds();
        assert_eq!((c.lower[0], c.upper[0]), (1000, 0));
        assert_eq!(
            (c.lower[1], c.upper[1]),
            (0, 0),
            "an unbounded estimate counts nothing"
        );
    }

    #[test]
    fn monitoring_integrates_exactly_as_without_bounds_and_counts_the_steps_beyond() {
        let mut monitored = Projection::new([Some(mass(1.0, 3.0))], false);
        let mut theta = [2.0];
        let mut plain = 2.0f64;
        for k in 0..100 {
            let r = if k < 50 { 0.3 } else { -0.01 };
            monitored.integrate(&mut theta, &[r], 0.1);
            plain += 0.1 * r;
            assert_eq!(theta[0].to_bits(), plain.to_bits());
        }
        let c = monitored.on_bounds();
        assert!(c.upper[0] > 0 && c.lower[0] == 0, "{c:?}");
    }
}
