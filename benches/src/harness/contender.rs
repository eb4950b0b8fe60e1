//! The contenders of a rate ([`Contender`], [`contenders`]): their stage ids and labels, their
//! round order, and which stage runner one round of each is.
//!
//! Separate because a contender is the unit the run interleaves and merges: the run loops over
//! them, [`super::merge`] merges per contender, and only this file knows which runner a
//! contender's round is.

use super::args::{BenchArgs, StageKind};
use super::stages::{cyclictest_stage, loop_stage, product_stage, timer_stage, transport_label};
use super::{Ctx, HarnessError};
use crate::peer::ReleaseArg;
use crate::product::Launcher;
use crate::report::Stage;
use crate::transport::TransportKind;

/// One contender of a rate: what runs in each of its rounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Contender {
    /// The timer baseline.
    Timer,
    /// cyclictest.
    Cyclictest,
    /// The product's daemons, the controller released this way.
    Product(ReleaseArg),
    /// The socket loop over a transport, its controller released this way.
    Loop(TransportKind, ReleaseArg),
}

impl Contender {
    /// Stage id: `timer`, `cyclictest`, `product`, `product-offset`, `uds`, `uds-offset`, …
    /// (the default release, `on_state`, has the plain id).
    pub fn id(self) -> String {
        let suffix = |m: ReleaseArg| match m {
            ReleaseArg::OnState => "",
            ReleaseArg::Offset => "-offset",
            ReleaseArg::OnStateBlock => "-block",
        };
        match self {
            Contender::Timer => "timer".into(),
            Contender::Cyclictest => "cyclictest".into(),
            Contender::Product(m) => format!("product{}", suffix(m)),
            Contender::Loop(k, m) => format!("{}{}", k.name(), suffix(m)),
        }
    }

    /// Table label.
    pub fn label(self) -> String {
        match self {
            Contender::Timer => "timer baseline".into(),
            Contender::Cyclictest => "cyclictest".into(),
            Contender::Product(m) => format!("product (iceoryx2), {}", m.name()),
            Contender::Loop(TransportKind::Iceoryx2, m) => {
                format!("loop, iceoryx2 (peers), {}", m.name())
            }
            Contender::Loop(k, m) => format!("loop over {}, {}", transport_label(k), m.name()),
        }
    }
}

/// The contenders of every rate, in round order: timer, cyclictest, the product in each
/// release mode, then each transport's loop in each release mode.
pub fn contenders(args: &BenchArgs) -> Vec<Contender> {
    let mut v = vec![Contender::Timer, Contender::Cyclictest];
    v.extend(args.release_modes.iter().map(|&m| Contender::Product(m)));
    if !args.skip.contains(&StageKind::Loops) {
        for &t in &args.transports {
            v.extend(args.release_modes.iter().map(|&m| Contender::Loop(t, m)));
        }
    }
    v
}

/// Runs round `k` of contender `c` into `DIR/<group>/<id>/round-<k>/`.
#[allow(clippy::too_many_arguments)]
pub(super) fn run_round(
    ctx: &mut Ctx,
    group: &str,
    c: Contender,
    k: usize,
    launcher: &Result<Launcher, String>,
    args: &BenchArgs,
    rate: f64,
    dur: f64,
) -> Result<Stage, HarnessError> {
    let g = format!("{group}/{}", c.id());
    let round = format!("round-{k}");
    let skip = |s: StageKind| args.skip.contains(&s);
    let mut st = match c {
        Contender::Timer => timer_stage(ctx, &g, &round, rate, dur)?,
        Contender::Cyclictest => {
            cyclictest_stage(ctx, &g, &round, rate, dur, skip(StageKind::Cyclictest))?
        }
        Contender::Product(m) => product_stage(
            ctx,
            &g,
            &round,
            launcher,
            m,
            rate,
            dur,
            skip(StageKind::Product),
        )?,
        Contender::Loop(t, m) => loop_stage(ctx, &g, &round, t, m, rate, dur)?,
    };
    st.id = c.id();
    st.label = c.label();
    Ok(st)
}
