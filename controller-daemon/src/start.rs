//! How a controller starts: from the operator's last word, not from the scenario or a
//! setpoint history.
//!
//! # Overview
//!
//! [`decide`] takes what the instance's runtime directory holds ([`rtdrive_edge::runtime`]) —
//! the operator's last word and the previous controller's marker — and the service's
//! `[controller] start` and `resume_after_restart`, and returns the [`Start`] of the control
//! cycle with the lines to log:
//!
//! | runtime directory | start |
//! | --- | --- |
//! | no word (the first start after a boot, or a supervised run) | `[controller] start` (`held` by default; `active` is warned of) |
//! | a word, and the previous controller ended cleanly (a signal, the end of a run) | the word: `held`, or `active`, with its goal or reference |
//! | a word, and the previous controller's marker still there (a crash, a watchdog kill, a fault exit) | `held` with the word's target, unless `resume_after_restart` |
//! | a word or marker that cannot be read | `held` with the scenario's target, and an error naming the file |
//!
//! A word given for another scenario (another digest) keeps its state but not its target.
//!
//! # Why
//!
//! What a restarted controller does must not depend on which client happens to be alive to
//! hand it a setpoint, nor restart the scenario's motion by itself: a hold stays a hold, and a
//! restart nobody asked for waits for an operator (`docs/runtime.md`, "Operating states").

use rtdrive_config::service::StartState;
use rtdrive_edge::runtime::{OperatorWord, RunMarker, WordState, WordTarget};
use rtdrive_ipc::{OperatingState, StateReason};
use rtdrive_loop::controller::{Start, Target};

/// What [`decide`] decided.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub start: Start,
    /// The word to keep from now on (the start's state and target).
    pub word: OperatorWord,
    /// What to log, in order (`warning:` / `error:` prefixed where it is one).
    pub lines: Vec<String>,
}

/// The start of a controller of scenario `digest`. See the [module docs](self).
pub fn decide(
    start: StartState,
    resume_after_restart: bool,
    word: Result<Option<OperatorWord>, String>,
    previous: Result<Option<RunMarker>, String>,
    digest: u64,
    now_ns: u64,
) -> Decision {
    let digest_hex = format!("{digest:016x}");
    let mut lines = Vec::new();
    let unclean = match &previous {
        Ok(None) => None,
        Ok(Some(m)) => Some(format!(
            "the previous controller (pid {}) did not end cleanly (a crash, a watchdog kill or a \
             fault exit)",
            m.pid
        )),
        Err(e) => Some(format!(
            "the previous controller's marker cannot be read ({e})"
        )),
    };
    let word = match word {
        Ok(w) => w,
        Err(e) => {
            lines.push(format!(
                "error: the operator's last word cannot be read ({e}): starting held on the \
                 scenario's target"
            ));
            return held(
                None,
                StateReason::UnrequestedRestart,
                digest_hex,
                now_ns,
                lines,
            );
        }
    };
    let Some(word) = word else {
        let (state, note) = match start {
            StartState::Held => (
                OperatingState::Held,
                "held ([controller] start = \"held\"): no motion until `rtdrive resume`"
                    .to_string(),
            ),
            StartState::Active => {
                lines.push(
                    "warning: [controller] start = \"active\": this controller drives from its \
                     first state without an operator's `rtdrive resume`"
                        .into(),
                );
                (
                    OperatingState::Active,
                    "active ([controller] start = \"active\")".to_string(),
                )
            }
        };
        if let Some(why) = unclean {
            lines.push(format!("warning: {why}; no operator's word is kept"));
        }
        lines.push(format!("operating state at start: {note}"));
        let word = OperatorWord {
            state: word_state(state),
            target: None,
            scenario_digest: digest_hex,
            by: "start".into(),
            written_unix_s: 0.0,
        };
        return Decision {
            start: Start {
                state,
                reason: StateReason::Start,
                target: None,
                setpoints_from_ns: now_ns,
            },
            word,
            lines,
        };
    };
    let target = if word.scenario_digest == digest_hex {
        word.target
    } else {
        if word.target.is_some() {
            lines.push(format!(
                "warning: the operator's kept target was given for scenario {}, not this one \
                 ({digest_hex}): the scenario's own target is used",
                word.scenario_digest
            ));
        }
        None
    };
    let describe = describe_target(target.as_ref());
    match (unclean, word.state) {
        (Some(why), WordState::Active) if !resume_after_restart => {
            lines.push(format!(
                "warning: {why}: held until `rtdrive resume` (the operator's last word was active, \
                 {describe}; [controller] resume_after_restart = true would resume it)"
            ));
            held(
                target,
                StateReason::UnrequestedRestart,
                digest_hex,
                now_ns,
                lines,
            )
        }
        (unclean, state) => {
            match (unclean, state) {
                (Some(why), WordState::Active) => lines.push(format!(
                    "warning: {why}: resuming the operator's last word \
                     ([controller] resume_after_restart = true)"
                )),
                (Some(why), WordState::Held) => {
                    lines.push(format!("warning: {why}: the operator's last word is held"))
                }
                (None, _) => {}
            }
            let state = match state {
                WordState::Held => OperatingState::Held,
                WordState::Active => OperatingState::Active,
            };
            lines.push(format!(
                "operating state at start: {} from the operator's last word ({}, {describe})",
                state.as_str(),
                word.by
            ));
            Decision {
                start: Start {
                    state,
                    reason: StateReason::OperatorWord,
                    target: target.map(cycle_target),
                    setpoints_from_ns: now_ns,
                },
                word: OperatorWord {
                    target,
                    scenario_digest: digest_hex,
                    ..word
                },
                lines,
            }
        }
    }
}

fn held(
    target: Option<WordTarget>,
    reason: StateReason,
    digest_hex: String,
    now_ns: u64,
    lines: Vec<String>,
) -> Decision {
    Decision {
        start: Start {
            state: OperatingState::Held,
            reason,
            target: target.map(cycle_target),
            setpoints_from_ns: now_ns,
        },
        word: OperatorWord {
            state: WordState::Held,
            target,
            scenario_digest: digest_hex,
            by: reason.as_str().into(),
            written_unix_s: 0.0,
        },
        lines,
    }
}

fn word_state(s: OperatingState) -> WordState {
    if s == OperatingState::Active {
        WordState::Active
    } else {
        WordState::Held
    }
}

fn describe_target(t: Option<&WordTarget>) -> String {
    match t {
        None => "the scenario's target".into(),
        Some(WordTarget::Goal { x, y, theta }) => format!("goal ({x}, {y}, {theta})"),
        Some(WordTarget::Reference {
            x0,
            y0,
            theta0,
            v,
            omega,
            ..
        }) => format!("reference ({x0}, {y0}, {theta0}, v {v}, ω {omega})"),
    }
}

/// The cycle's [`Target`] of a kept one.
pub fn cycle_target(t: WordTarget) -> Target {
    t.to_cycle()
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: u64 = 0xabc;

    fn word(state: WordState, digest: u64) -> OperatorWord {
        OperatorWord {
            state,
            target: Some(WordTarget::Goal {
                x: 2.0,
                y: 3.0,
                theta: 0.0,
            }),
            scenario_digest: format!("{digest:016x}"),
            by: "setpoint 4 from pid 9".into(),
            written_unix_s: 1.0,
        }
    }

    fn marker() -> RunMarker {
        RunMarker {
            pid: 77,
            started_unix_s: 0.0,
        }
    }

    #[test]
    fn without_a_word_the_service_file_decides_and_active_is_warned_of() {
        let d = decide(StartState::Held, false, Ok(None), Ok(None), D, 5);
        assert_eq!(d.start.state, OperatingState::Held);
        assert_eq!(
            (d.start.reason, d.start.setpoints_from_ns),
            (StateReason::Start, 5)
        );
        let d = decide(StartState::Active, false, Ok(None), Ok(None), D, 5);
        assert_eq!(d.start.state, OperatingState::Active);
        assert!(d.lines[0].starts_with("warning:"), "{:?}", d.lines);
    }

    #[test]
    fn a_hold_stays_a_hold_and_a_goal_is_the_goal_after_a_restart() {
        for previous in [Ok(None), Ok(Some(marker()))] {
            for resume in [false, true] {
                let d = decide(
                    StartState::Active,
                    resume,
                    Ok(Some(word(WordState::Held, D))),
                    previous.clone(),
                    D,
                    0,
                );
                assert_eq!(d.start.state, OperatingState::Held);
                assert_eq!(
                    d.start.target,
                    Some(Target::Goal {
                        x: 2.0,
                        y: 3.0,
                        theta: 0.0
                    })
                );
            }
        }
    }

    #[test]
    fn an_unrequested_restart_holds_an_active_word_unless_it_may_resume() {
        let active = || Ok(Some(word(WordState::Active, D)));
        let d = decide(StartState::Held, false, active(), Ok(Some(marker())), D, 0);
        assert_eq!(
            (d.start.state, d.start.reason),
            (OperatingState::Held, StateReason::UnrequestedRestart)
        );
        assert!(
            d.start.target.is_some(),
            "the target is kept for the resume"
        );
        assert_eq!(d.word.state, WordState::Held);
        let d = decide(StartState::Held, true, active(), Ok(Some(marker())), D, 0);
        assert_eq!(d.start.state, OperatingState::Active);
        // A clean restart (asked for) resumes the word.
        let d = decide(StartState::Held, false, active(), Ok(None), D, 0);
        assert_eq!(
            (d.start.state, d.start.reason),
            (OperatingState::Active, StateReason::OperatorWord)
        );
        // Unreadable files: held.
        let d = decide(StartState::Active, true, Err("bad".into()), Ok(None), D, 0);
        assert_eq!(d.start.state, OperatingState::Held);
        assert!(d.lines[0].starts_with("error:"));
        let d = decide(StartState::Active, false, active(), Err("bad".into()), D, 0);
        assert_eq!(d.start.state, OperatingState::Held);
    }

    #[test]
    fn a_target_of_another_scenario_is_not_used() {
        let d = decide(
            StartState::Held,
            false,
            Ok(Some(word(WordState::Active, 0x999))),
            Ok(None),
            D,
            0,
        );
        assert_eq!(d.start.state, OperatingState::Active);
        assert_eq!(d.start.target, None);
        assert!(d.lines.iter().any(|l| l.contains("not this one")));
    }
}
