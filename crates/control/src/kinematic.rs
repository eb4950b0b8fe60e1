//! Kinematic regulation with wheel-speed adaptation (SPEC §2, §3; paper section 6.1).
//!
//! The robot is commanded in wheel speeds, and the map from wheel speeds to body velocities
//! depends on the wheel radius R and the axle length L, which are uncertain. The law designs the
//! body velocities (ν_d, ω_d) that make V1 = ½(ρ² + φ² + λβ²) decrease, converts them to wheel
//! speeds with the *estimated* parameters η̂ = (1/R̂, L̂/R̂), and adapts η̂ so that the composite
//! V = V1 + Σ γ_i η̃_i²/(2η_i) decreases whatever the true parameters are.

use crate::angles::{sinc2, Polar};
use crate::projection::{OnBounds, Projection};
use core::f64::consts::PI;
use nalgebra::Vector2;

/// Which form of the law runs (SPEC §8).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KinematicVariant {
    /// Adaptation (4).
    Adaptive,
    /// The improved law of §2.1 with Q = I, using the measured applied velocities.
    AdaptiveQ,
    /// Estimates frozen at their initial values.
    Native,
    /// True parameters, no adaptation.
    Ideal,
}

/// Wheel geometry: radius R and axle length (track width) L.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelGeometry {
    pub wheel_radius: f64,
    pub axle_length: f64,
}

impl WheelGeometry {
    /// η = (1/R, L/R), the parameters the wheel-speed map is linear in.
    pub fn eta(&self) -> Vector2<f64> {
        Vector2::new(
            1.0 / self.wheel_radius,
            self.axle_length / self.wheel_radius,
        )
    }

    /// Body velocities (ν, ω) of wheel speeds (w_r, w_l).
    pub fn body_velocity(&self, w_r: f64, w_l: f64) -> (f64, f64) {
        (
            self.wheel_radius * (w_r + w_l) / 2.0,
            self.wheel_radius * (w_r - w_l) / self.axle_length,
        )
    }
}

/// Gains of the kinematic law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicGains {
    /// Velocity scale k_v = v_max/ρ0 (§3.1).
    pub k_v: f64,
    pub lambda: f64,
    pub sigma: f64,
    /// Γ = diag(γ1, γ2).
    pub gamma: Vector2<f64>,
}

/// Everything the law computes at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KinematicOutput {
    pub nu_d: f64,
    pub omega_d: f64,
    /// Commanded wheel speeds (w_r, w_l).
    pub wheel_speed_r: f64,
    pub wheel_speed_l: f64,
    /// η̂' (zero for the frozen variants).
    pub eta_hat_rate: Vector2<f64>,
}

/// The designed body velocities (ν_d, ω_d) of §3.1 for a polar state.
#[inline]
pub fn designed_velocity(g: &KinematicGains, q: Polar) -> (f64, f64) {
    let nu_d = g.k_v * q.rho * q.beta.cos();
    let omega_d = g.k_v * (q.phi + g.lambda * q.beta) / g.lambda * sinc2(q.beta) + g.sigma * q.beta;
    (nu_d, omega_d)
}

/// V1 = ½(ρ² + φ² + λβ²).
#[inline]
pub fn v1(lambda: f64, q: Polar) -> f64 {
    0.5 * (q.rho * q.rho + q.phi * q.phi + lambda * q.beta * q.beta)
}

/// The kinematic regulator with its adaptation state.
#[derive(Debug, Clone)]
pub struct KinematicRegulator {
    gains: KinematicGains,
    variant: KinematicVariant,
    eta_hat: Vector2<f64>,
    dt: f64,
    last_designed: Option<(f64, f64)>,
    frozen: bool,
    /// Bounds on (η̂1, η̂2), projected or monitored (SPEC §7.3); `None`: the paper's law.
    projection: Option<Projection<2>>,
}

impl KinematicRegulator {
    /// A regulator running at `rate_hz`. `estimate` is the initial R̂, L̂; `truth` is used only by
    /// the `Ideal` variant.
    pub fn new(
        gains: KinematicGains,
        variant: KinematicVariant,
        estimate: WheelGeometry,
        truth: WheelGeometry,
        rate_hz: f64,
    ) -> Self {
        let eta_hat = match variant {
            KinematicVariant::Ideal => truth.eta(),
            _ => estimate.eta(),
        };
        KinematicRegulator {
            gains,
            variant,
            eta_hat,
            dt: 1.0 / rate_hz,
            last_designed: None,
            frozen: false,
            projection: None,
        }
    }

    /// The same law with its estimates (η̂1 = 1/R̂, η̂2 = L̂/R̂) bounded (SPEC §7.3).
    pub fn with_projection(mut self, projection: Projection<2>) -> Self {
        self.projection = Some(projection);
        self
    }

    pub fn projection(&self) -> Option<&Projection<2>> {
        self.projection.as_ref()
    }

    /// The steps each estimate spent at its bounds (empty without bounds).
    pub fn on_bounds(&self) -> OnBounds {
        self.projection
            .as_ref()
            .map_or_else(OnBounds::default, Projection::on_bounds)
    }

    /// The rate η̂ integrates at the current estimates when the law's rate is `rate`: the
    /// projection of it when the law projects, `rate` itself otherwise (continuous time).
    pub fn projected_rate(&self, rate: Vector2<f64>) -> Vector2<f64> {
        match &self.projection {
            Some(p) => {
                let r = p.rates(&[self.eta_hat.x, self.eta_hat.y], &[rate.x, rate.y]);
                Vector2::new(r[0], r[1])
            }
            None => rate,
        }
    }

    pub fn gains(&self) -> &KinematicGains {
        &self.gains
    }

    pub fn variant(&self) -> KinematicVariant {
        self.variant
    }

    /// The current η̂.
    pub fn eta_hat(&self) -> Vector2<f64> {
        self.eta_hat
    }

    /// Takes the estimate (η̂) of `other`, a regulator of the same scenario.
    pub fn keep_estimate_of(&mut self, other: &KinematicRegulator) {
        self.eta_hat = other.eta_hat;
        if let (Some(p), Some(o)) = (&mut self.projection, &other.projection) {
            p.keep_counts_of(o);
        }
    }

    /// The calibration a user reads: R̂ = 1/η̂1, L̂ = η̂2/η̂1.
    pub fn estimate(&self) -> WheelGeometry {
        WheelGeometry {
            wheel_radius: 1.0 / self.eta_hat.x,
            axle_length: self.eta_hat.y / self.eta_hat.x,
        }
    }

    fn adapts(&self) -> bool {
        matches!(
            self.variant,
            KinematicVariant::Adaptive | KinematicVariant::AdaptiveQ
        )
    }

    /// The law at state `q` with the current estimates. `mismatch` is û − u (applied minus
    /// designed body velocities), used by `AdaptiveQ` only.
    pub fn evaluate(&self, q: Polar, mismatch: Option<(f64, f64)>) -> KinematicOutput {
        let g = &self.gains;
        let (nu_d, omega_d) = designed_velocity(g, q);
        let wheel_speed_r = self.eta_hat.x * nu_d + self.eta_hat.y * omega_d / 2.0;
        let wheel_speed_l = self.eta_hat.x * nu_d - self.eta_hat.y * omega_d / 2.0;
        let eta_hat_rate = if self.adapts() {
            let (c, s) = (q.beta.cos(), q.beta.sin());
            // ν_d (G^T ∇V1^T)_1 written without the 1/ρ of g_ν (ν_d carries a factor ρ).
            let nu_term = -g.k_v * c * (q.rho * q.rho * c - (q.phi + g.lambda * q.beta) * s);
            let omega_term = -g.lambda * q.beta * omega_d;
            let (q_nu, q_omega) = match (self.variant, mismatch) {
                (KinematicVariant::AdaptiveQ, Some((dn, dw))) => (nu_d * dn, omega_d * dw),
                _ => (0.0, 0.0),
            };
            Vector2::new(
                -(nu_term + q_nu) / g.gamma.x,
                -(omega_term + q_omega) / g.gamma.y,
            )
        } else {
            Vector2::zeros()
        };
        KinematicOutput {
            nu_d,
            omega_d,
            wheel_speed_r,
            wheel_speed_l,
            eta_hat_rate,
        }
    }

    /// One control period: evaluate at the sampled state and integrate η̂ by forward Euler
    /// (SPEC §7). `measured_velocity` is the applied (ν, ω) the robot reports, if any.
    pub fn step(&mut self, q: Polar, measured_velocity: Option<(f64, f64)>) -> KinematicOutput {
        let mismatch = match (measured_velocity, self.last_designed) {
            (Some((nu, omega)), Some((nu_d, omega_d))) => Some((nu - nu_d, omega - omega_d)),
            _ => None,
        };
        let out = self.evaluate(q, mismatch);
        if !self.frozen {
            match &mut self.projection {
                None => self.eta_hat += out.eta_hat_rate * self.dt,
                Some(p) => {
                    let mut eta = [self.eta_hat.x, self.eta_hat.y];
                    p.integrate(&mut eta, &[out.eta_hat_rate.x, out.eta_hat_rate.y], self.dt);
                    self.eta_hat = Vector2::new(eta[0], eta[1]);
                }
            }
        }
        self.last_designed = Some((out.nu_d, out.omega_d));
        out
    }

    /// Freezes (or resumes) adaptation, e.g. while the inputs are stale.
    pub fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// The composite Lyapunov function V = V1 + Σ γ_i η̃_i²/(2η_i) against true parameters.
    pub fn lyapunov(&self, q: Polar, truth: WheelGeometry) -> f64 {
        let eta = truth.eta();
        let e = self.eta_hat - eta;
        v1(self.gains.lambda, q)
            + self.gains.gamma.x * e.x * e.x / (2.0 * eta.x)
            + self.gains.gamma.y * e.y * e.y / (2.0 * eta.y)
    }

    /// The closed form V' = −k_v ρ² cos²β − λσβ² (minus Σ(û_i − u_i)² for `AdaptiveQ`).
    pub fn lyapunov_rate(&self, q: Polar, mismatch: Option<(f64, f64)>) -> f64 {
        let g = &self.gains;
        let c = q.beta.cos();
        let mut r = -g.k_v * q.rho * q.rho * c * c - g.lambda * g.sigma * q.beta * q.beta;
        if let (KinematicVariant::AdaptiveQ, Some((dn, dw))) = (self.variant, mismatch) {
            r -= dn * dn + dw * dw;
        }
        r
    }

    /// Overwrites the estimates (tests and restarts).
    pub fn set_eta_hat(&mut self, eta_hat: Vector2<f64>) {
        self.eta_hat = eta_hat;
    }
}

/// K(λ) = sup over |β| ≤ π of (π + λ|β|)|S(β)|/λ (§3.4).
pub fn k_of_lambda(lambda: f64) -> f64 {
    let f = |b: f64| (PI + lambda * b) * sinc2(b).abs() / lambda;
    // Dense scan, then golden-section refinement around the best grid point.
    let n = 4000;
    let mut best = (0.0, f(0.0));
    for i in 1..=n {
        let b = PI * i as f64 / n as f64;
        let v = f(b);
        if v > best.1 {
            best = (b, v);
        }
    }
    let h = PI / n as f64;
    let (mut a, mut c) = ((best.0 - h).max(0.0), (best.0 + h).min(PI));
    let phi = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..100 {
        let x1 = c - phi * (c - a);
        let x2 = a + phi * (c - a);
        if f(x1) > f(x2) {
            c = x2;
        } else {
            a = x1;
        }
    }
    f(0.5 * (a + c)).max(best.1)
}

/// Why a configured ρ0 cannot guarantee the velocity limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rho0Verdict {
    /// ρ0 is at least what the limits need.
    Guaranteed { needed: f64 },
    /// ρ0 is below what the limits need.
    TooSmall { configured: f64, needed: f64 },
    /// σπ ≥ ω_max: no ρ0 bounds ω_d by ω_max.
    SigmaTooLarge { sigma: f64, sigma_max: f64 },
}

/// The ρ0 that bounds |ν_d| ≤ v_max and |ω_d| ≤ ω_max (§3.4):
/// ρ0 = max(ρ(t0), K(λ) v_max/(ω_max − σπ)), defined only for σ < ω_max/π.
pub fn rho0_needed(
    lambda: f64,
    sigma: f64,
    v_max: f64,
    omega_max: f64,
    rho_start: f64,
) -> Option<f64> {
    let margin = omega_max - sigma * PI;
    if margin <= 0.0 {
        None
    } else {
        Some(rho_start.max(k_of_lambda(lambda) * v_max / margin))
    }
}

/// Checks a configured ρ0 against the rule of §3.4.
pub fn check_rho0(
    lambda: f64,
    sigma: f64,
    v_max: f64,
    omega_max: f64,
    rho_start: f64,
    rho0: f64,
) -> Rho0Verdict {
    match rho0_needed(lambda, sigma, v_max, omega_max, rho_start) {
        None => Rho0Verdict::SigmaTooLarge {
            sigma,
            sigma_max: omega_max / PI,
        },
        Some(needed) if rho0 < needed * (1.0 - 1e-6) => Rho0Verdict::TooSmall {
            configured: rho0,
            needed,
        },
        Some(needed) => Rho0Verdict::Guaranteed { needed },
    }
}

/// The sufficient Γ rule of §2: γ_i = a/η_i with a = κ·2V1(0)/(1 − Σ r_j²), r_j = η̃_j(0)/η_j.
/// `None` when the initial errors are too large (Σ r_j² ≥ 1) for any Γ to keep |η̃_i/η_i| < 1.
pub fn gamma_rule(
    v1_start: f64,
    eta: Vector2<f64>,
    eta_hat: Vector2<f64>,
    kappa: f64,
) -> Option<Vector2<f64>> {
    let r = (eta_hat - eta).component_div(&eta);
    let s = r.norm_squared();
    if s >= 1.0 {
        return None;
    }
    let a = kappa * 2.0 * v1_start / (1.0 - s);
    Some(Vector2::new(a / eta.x, a / eta.y))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn k_of_lambda_matches_spec() {
        assert!(
            (k_of_lambda(0.04) - 78.545).abs() < 5e-4,
            "{}",
            k_of_lambda(0.04)
        );
    }

    #[test]
    fn rho0_rule_gives_6_1l() {
        let needed = rho0_needed(0.04, 0.02, 25.0, 0.25, 270.0).unwrap();
        assert!((needed - 10491.18).abs() < 0.05, "{needed}");
        assert!(matches!(
            check_rho0(0.04, 0.8, 50.0, 0.5, 270.0, 660.0),
            Rho0Verdict::SigmaTooLarge { .. }
        ));
        assert!(matches!(
            check_rho0(0.04, 0.02, 25.0, 0.25, 270.0, 660.0),
            Rho0Verdict::TooSmall { .. }
        ));
    }

    #[test]
    fn gamma_rule_gives_6_1() {
        let truth = WheelGeometry {
            wheel_radius: 100.0,
            axle_length: 500.0,
        };
        let est = WheelGeometry {
            wheel_radius: 190.0,
            axle_length: 150.0,
        };
        let q = Polar {
            rho: 270.0,
            phi: 3.6,
            beta: 3.95,
        };
        let g = gamma_rule(v1(0.04, q), truth.eta(), est.eta(), 1.5).unwrap();
        assert!((g.x / 1.64511e8 - 1.0).abs() < 1e-5, "{}", g.x);
        assert!((g.y / 3.29023e5 - 1.0).abs() < 1e-5, "{}", g.y);
    }
}
