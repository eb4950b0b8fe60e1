//! Dynamic regulation by adaptive backstepping (SPEC §4, §5; paper sections 6.2 and 6.3).
//!
//! The kinematic law of §3 (with k_v = 1) becomes a *desired* velocity; backstepping turns the
//! velocity error into a force/moment law, and adaptation estimates the unknown mass m and inertia
//! I that the law needs. With actuator adaptation (§5) the controller also estimates R and R/L,
//! which map body force and moment to wheel torques. The composite Lyapunov function includes
//! every estimation error, so it decreases whatever the true parameters are. The paper's law has
//! no projection: the proof does not need the estimates to stay positive, and §10 reproduces runs
//! where Î turns negative. A scenario may bound them ([`crate::projection`], SPEC §7.3).

use crate::angles::{sinc2, sinc2_prime, Polar};
use crate::projection::{OnBounds, Projection};
use nalgebra::Vector2;

/// Which form of the law runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DynamicVariant {
    /// Adaptation of every estimate the law has.
    Adaptive,
    /// Estimates frozen at their initial values (A9).
    Native,
    /// Estimates equal to the true values, frozen.
    Ideal,
}

/// The parameters the dynamic law estimates. `wheel_radius_over_axle` is R/L (η_a2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicParams {
    pub mass: f64,
    pub inertia: f64,
    pub wheel_radius: f64,
    pub wheel_radius_over_axle: f64,
}

/// Gains of the dynamic law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicGains {
    pub lambda: f64,
    pub sigma: f64,
    /// K_b = diag(kb1, kb2).
    pub kb: Vector2<f64>,
    /// Γ_d = diag(γ_m, γ_I).
    pub gamma_d: Vector2<f64>,
    /// Γ_a = diag(γ_a1, γ_a2) (actuator adaptation only).
    pub gamma_a: Vector2<f64>,
    /// Adaptation dead zone: the estimates hold while ρ is below this (0: always adapt, as the
    /// paper and SPEC do). The rates carry 1/ρ (R̂', through the normalised speed ν/ρ even 1/ρ²):
    /// near the goal they turn a real robot's encoder quantisation into estimate drift.
    pub adapt_min_rho: f64,
}

/// The measured state the law needs: lifted polar pose and the *normalised* speed v = ν/ρ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicState {
    pub polar: Polar,
    pub v: f64,
    pub omega: f64,
}

/// Everything the law computes at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicOutput {
    pub v_d: f64,
    pub omega_d: f64,
    /// Forward force and moment the law designs.
    pub tau_v: f64,
    pub tau_omega: f64,
    /// Wheel torques commanded through the estimated actuator map.
    pub tau_r: f64,
    pub tau_l: f64,
    /// Rates of (m̂, Î, R̂, (R/L)^).
    pub rates: DynamicParams,
}

/// (m, I, R, R/L): the order of the dynamic law's estimates in its [`Projection`].
fn as_array(p: &DynamicParams) -> [f64; 4] {
    [p.mass, p.inertia, p.wheel_radius, p.wheel_radius_over_axle]
}

fn from_array(a: [f64; 4]) -> DynamicParams {
    DynamicParams {
        mass: a[0],
        inertia: a[1],
        wheel_radius: a[2],
        wheel_radius_over_axle: a[3],
    }
}

/// The dynamic regulator with its adaptation state.
#[derive(Debug, Clone)]
pub struct DynamicRegulator {
    gains: DynamicGains,
    variant: DynamicVariant,
    adapt_actuator: bool,
    estimate: DynamicParams,
    dt: f64,
    frozen: bool,
    /// Bounds on (m̂, Î, R̂, (R/L)^), projected or monitored (SPEC §7.3); `None`: the paper's law.
    projection: Option<Projection<4>>,
}

impl DynamicRegulator {
    /// `adapt_actuator` selects the §5 law (6.3); without it the actuator map uses the
    /// estimate's R and R/L as known values (6.2).
    pub fn new(
        gains: DynamicGains,
        variant: DynamicVariant,
        adapt_actuator: bool,
        estimate: DynamicParams,
        truth: DynamicParams,
        rate_hz: f64,
    ) -> Self {
        DynamicRegulator {
            gains,
            variant,
            adapt_actuator,
            estimate: if variant == DynamicVariant::Ideal {
                truth
            } else {
                estimate
            },
            dt: 1.0 / rate_hz,
            frozen: false,
            projection: None,
        }
    }

    /// The same law with its estimates (m̂, Î, R̂, (R/L)^, in that order) bounded (SPEC §7.3).
    pub fn with_projection(mut self, projection: Projection<4>) -> Self {
        self.projection = Some(projection);
        self
    }

    pub fn projection(&self) -> Option<&Projection<4>> {
        self.projection.as_ref()
    }

    /// The steps each estimate spent at its bounds (empty without bounds).
    pub fn on_bounds(&self) -> OnBounds {
        self.projection
            .as_ref()
            .map_or_else(OnBounds::default, Projection::on_bounds)
    }

    /// The rates the estimates integrate at the current estimates when the law's rates are
    /// `rates`: their projection when the law projects, `rates` themselves otherwise.
    pub fn projected_rates(&self, rates: DynamicParams) -> DynamicParams {
        match &self.projection {
            Some(p) => {
                let r = p.rates(&as_array(&self.estimate), &as_array(&rates));
                from_array(r)
            }
            None => rates,
        }
    }

    pub fn gains(&self) -> &DynamicGains {
        &self.gains
    }

    pub fn variant(&self) -> DynamicVariant {
        self.variant
    }

    pub fn adapts_actuator(&self) -> bool {
        self.adapt_actuator
    }

    /// Takes the estimate of `other`, a regulator of the same scenario.
    pub fn keep_estimate_of(&mut self, other: &DynamicRegulator) {
        self.estimate = other.estimate;
        if let (Some(p), Some(o)) = (&mut self.projection, &other.projection) {
            p.keep_counts_of(o);
        }
    }

    /// The current estimates.
    pub fn estimate(&self) -> DynamicParams {
        self.estimate
    }

    pub fn set_estimate(&mut self, estimate: DynamicParams) {
        self.estimate = estimate;
    }

    pub fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// The law at state `s` with the current estimates.
    pub fn evaluate(&self, s: DynamicState) -> DynamicOutput {
        let g = &self.gains;
        let Polar { rho, phi, beta } = s.polar;
        let (v, omega) = (s.v, s.omega);
        let (sb, cb) = beta.sin_cos();
        let lam = g.lambda;
        let sinc = sinc2(beta);
        let v_d = cb;
        let omega_d = (phi + lam * beta) / lam * sinc + g.sigma * beta;
        // Polar kinematics in normalised form, with the measured (v, ω).
        let phi_dot = v * sb;
        let beta_dot = v * sb - omega;
        let v_d_dot = -sb * beta_dot;
        let omega_d_dot = sinc / lam * phi_dot
            + (sinc + (phi + lam * beta) / lam * sinc2_prime(beta) + g.sigma) * beta_dot;
        let regressor_v = v_d_dot - v * v * cb;
        let regressor_omega = omega_d_dot;
        let delta1 = -rho * rho * cb + (phi + lam * beta) * sb;
        let v_err = v - v_d;
        let omega_err = omega - omega_d;
        let e = &self.estimate;
        // τ_v/ρ: kept separate so the R̂ rate needs no division by ρ.
        let tau_v_over_rho = e.mass * regressor_v - g.kb.x * v_err - delta1;
        let tau_v = rho * tau_v_over_rho;
        let tau_omega = e.inertia * regressor_omega - g.kb.y * omega_err + lam * beta;
        let tau_r = e.wheel_radius * tau_v / 2.0 + e.wheel_radius_over_axle * tau_omega;
        let tau_l = e.wheel_radius * tau_v / 2.0 - e.wheel_radius_over_axle * tau_omega;
        let rates = if self.variant == DynamicVariant::Adaptive {
            let (dr, drl) = if self.adapt_actuator {
                (
                    -tau_v_over_rho * v_err / g.gamma_a.x,
                    -tau_omega * omega_err / g.gamma_a.y,
                )
            } else {
                (0.0, 0.0)
            };
            DynamicParams {
                mass: -regressor_v * v_err / g.gamma_d.x,
                inertia: -regressor_omega * omega_err / g.gamma_d.y,
                wheel_radius: dr,
                wheel_radius_over_axle: drl,
            }
        } else {
            DynamicParams {
                mass: 0.0,
                inertia: 0.0,
                wheel_radius: 0.0,
                wheel_radius_over_axle: 0.0,
            }
        };
        DynamicOutput {
            v_d,
            omega_d,
            tau_v,
            tau_omega,
            tau_r,
            tau_l,
            rates,
        }
    }

    /// One control period: evaluate and integrate the estimates by forward Euler (SPEC §7).
    pub fn step(&mut self, s: DynamicState) -> DynamicOutput {
        let out = self.evaluate(s);
        if !self.frozen && s.polar.rho >= self.gains.adapt_min_rho {
            let (e, r, dt) = (&mut self.estimate, &out.rates, self.dt);
            match &mut self.projection {
                None => {
                    e.mass += dt * r.mass;
                    e.inertia += dt * r.inertia;
                    e.wheel_radius += dt * r.wheel_radius;
                    e.wheel_radius_over_axle += dt * r.wheel_radius_over_axle;
                }
                Some(p) => {
                    let mut theta = as_array(e);
                    p.integrate(&mut theta, &as_array(r), dt);
                    *e = from_array(theta);
                }
            }
        }
        out
    }

    /// The composite Lyapunov function (V3 of §4.2, V4 of §5 with actuator adaptation).
    pub fn lyapunov(&self, s: DynamicState, truth: DynamicParams) -> f64 {
        let g = &self.gains;
        let out = self.evaluate(s);
        let (v_err, omega_err) = (s.v - out.v_d, s.omega - out.omega_d);
        let e = &self.estimate;
        let (dm, di) = (e.mass - truth.mass, e.inertia - truth.inertia);
        let mut v = crate::kinematic::v1(g.lambda, s.polar)
            + 0.5 * (truth.mass * v_err * v_err + truth.inertia * omega_err * omega_err)
            + 0.5 * (g.gamma_d.x * dm * dm + g.gamma_d.y * di * di);
        if self.adapt_actuator {
            let dr = e.wheel_radius - truth.wheel_radius;
            let drl = e.wheel_radius_over_axle - truth.wheel_radius_over_axle;
            v += g.gamma_a.x * dr * dr / (2.0 * truth.wheel_radius)
                + g.gamma_a.y * drl * drl / (2.0 * truth.wheel_radius_over_axle);
        }
        v
    }

    /// The closed form V' = −ρ² cos²β − λσβ² − kb1 ṽ² − kb2 ω̃².
    pub fn lyapunov_rate(&self, s: DynamicState) -> f64 {
        let g = &self.gains;
        let out = self.evaluate(s);
        let (v_err, omega_err) = (s.v - out.v_d, s.omega - out.omega_d);
        let Polar { rho, beta, .. } = s.polar;
        let c = beta.cos();
        -rho * rho * c * c
            - g.lambda * g.sigma * beta * beta
            - g.kb.x * v_err * v_err
            - g.kb.y * omega_err * omega_err
    }
}
