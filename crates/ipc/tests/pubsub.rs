//! Publish/subscribe behaviour of every payload, in one thread and across threads.

mod common;

use common::TestEnv;
use rtdrive_ipc::*;

fn state(seq: u64) -> StateSample {
    StateSample {
        seq,
        t_pub_ns: 1_000 + seq,
        sim_time_s: seq as f64 * 0.001,
        x: 1.0,
        y: -2.0,
        theta: 0.25,
        v: 0.5,
        omega: -0.125,
        wheel_speed_r: 3.0,
        wheel_speed_l: 4.0,
        flags: StateSample::VALID_POSE | StateSample::VALID_VELOCITY | StateSample::SIMULATED,
        incarnation: 1,
    }
}

fn command(seq: u64) -> WheelTorqueCommand {
    WheelTorqueCommand {
        seq,
        answers_seq: seq,
        t_release_ns: 10,
        t_publish_ns: 20,
        u: [0.75, -0.75],
        kind: CommandKind::WheelTorques.into(),
        mode: ControlMode::Track.into(),
        flags: WheelTorqueCommand::SATURATED,
        incarnation: 1,
        origin: 0x0123_4567_89ab_cdef,
    }
}

/// Publishes `value` and checks the subscriber gets exactly it back.
fn round_trip<T: Payload + PartialEq>(node: &IpcNode, config: &IpcConfig, value: T) {
    let mut rx = Subscriber::<T>::create(node, config).unwrap();
    let tx = Publisher::<T>::create(node, config).unwrap();
    assert_eq!(
        rx.try_receive().unwrap(),
        None,
        "{}: queue starts empty",
        rx.service()
    );
    tx.publish(&value).unwrap();
    assert_eq!(rx.try_receive().unwrap(), Some(value), "{}", rx.service());
    assert_eq!(rx.try_receive().unwrap(), None);
}

#[test]
fn every_payload_round_trips_in_one_process() {
    let env = TestEnv::new("rt1");
    let node = open_node(&env.config, "rtdrive-bench-rt1").unwrap();
    round_trip(&node, &env.config, state(7));
    round_trip(&node, &env.config, command(8));
    round_trip(
        &node,
        &env.config,
        Setpoint {
            seq: 3,
            goal: [1.0, 2.0, 0.5],
            reference: [0.0, 0.0, 0.0, 0.3, 0.1],
            kind: SetpointKind::Goal.into(),
            law: 2,
            variant: 1,
            t_sent_ns: 77,
            velocity: [0.2, -0.1],
            pose: [1.0, 2.0, 3.0],
            flags: Setpoint::HAS_POSE,
            sender_pid: 42,
            reserved: 0,
        },
    );
    round_trip(
        &node,
        &env.config,
        ControllerStatus {
            seq: 4,
            cycles: 1000,
            misses: 1,
            rate_hz: 1000.0,
            estimates: [0.05, 0.3, 12.0, f64::NAN],
            pid: 42,
            ..Default::default()
        }
        .with_nan_free_compare(),
    );
    round_trip(
        &node,
        &env.config,
        PlantStatus {
            seq: 5,
            ticks: 77,
            e2e_p99_ns: 12_345,
            sim_time_s: 1.5,
            pid: 43,
            ..Default::default()
        },
    );
}

/// NaN != NaN would fail the equality check of `round_trip`; replace NaN by a marker.
trait NanFree {
    fn with_nan_free_compare(self) -> Self;
}
impl NanFree for ControllerStatus {
    fn with_nan_free_compare(mut self) -> Self {
        for e in &mut self.estimates {
            if e.is_nan() {
                *e = -1.0;
            }
        }
        self
    }
}

#[test]
fn take_latest_returns_the_newest_and_counts_the_rest() {
    let env = TestEnv::new("latest");
    let node = open_node(&env.config, "rtdrive-bench-latest").unwrap();
    let mut rx = StateSubscriber::create(&node, &env.config).unwrap();
    let tx = StatePublisher::create(&node, &env.config).unwrap();

    assert_eq!(rx.take_latest().unwrap(), None);
    assert_eq!(rx.last_drain(), Drain::default());

    for seq in 1..=3 {
        tx.publish(&state(seq)).unwrap();
    }
    let latest = rx.take_latest().unwrap().unwrap();
    assert_eq!(latest.seq, 3);
    assert_eq!(
        rx.last_drain(),
        Drain {
            received: 3,
            discarded: 2,
            missed: 0
        }
    );
    assert_eq!(rx.take_latest().unwrap(), None);

    // Overflow the queue (default depth 4): the oldest samples are overwritten and show
    // up as `missed` through the seq gap.
    for seq in 4..=13 {
        tx.publish(&state(seq)).unwrap();
    }
    assert_eq!(rx.take_latest().unwrap().unwrap().seq, 13);
    let d = rx.last_drain();
    assert_eq!(d.received, 4);
    assert_eq!(d.discarded, 3);
    assert_eq!(d.missed, 6);
    let s = rx.stats();
    assert_eq!(
        (s.received, s.discarded, s.missed, s.restarts),
        (7, 5, 6, 0)
    );
}

#[test]
fn late_subscriber_gets_history_but_not_for_commands() {
    let env = TestEnv::new("hist");
    let node = open_node(&env.config, "rtdrive-bench-hist").unwrap();
    // The pair's real-time command service keeps no history: a late plant must not apply an
    // old command.
    let rt = env.config.rt(Pairing(7));
    let st = StatePublisher::create(&node, &env.config).unwrap();
    let ct = CommandPublisher::create(&node, &rt).unwrap();
    st.publish(&state(1)).unwrap();
    st.publish(&state(2)).unwrap();
    ct.publish(&command(1)).unwrap();

    let mut sr = StateSubscriber::create(&node, &env.config).unwrap();
    let mut cr = CommandSubscriber::create(&node, &rt).unwrap();
    let mut sr_no_hist = StateSubscriber::builder(&node, &env.config)
        .history(false)
        .create()
        .unwrap();
    // History is delivered on the publisher's next send (connection update).
    st.publish(&state(3)).unwrap();
    ct.publish(&command(2)).unwrap();
    assert_eq!(sr.try_receive().unwrap().map(|s| s.seq), Some(2));
    assert_eq!(sr.try_receive().unwrap().map(|s| s.seq), Some(3));
    assert_eq!(sr_no_hist.try_receive().unwrap().map(|s| s.seq), Some(3));
    assert_eq!(cr.try_receive().unwrap().map(|c| c.seq), Some(2));
}

#[test]
fn instances_do_not_cross_talk() {
    let env = TestEnv::new("xtalk");
    let a = env.sibling("a");
    let b = env.sibling("b");
    let node_a = open_node(&a, "rtdrive-bench-a").unwrap();
    let node_b = open_node(&b, "rtdrive-bench-b").unwrap();

    let mut rx_a = StateSubscriber::create(&node_a, &a).unwrap();
    let mut cmd_rx_a = CommandSubscriber::create(&node_a, &a).unwrap();
    let tx_a = StatePublisher::create(&node_a, &a).unwrap();
    // Each instance has its own single-publisher service: b can publish too.
    let tx_b = StatePublisher::create(&node_b, &b).unwrap();
    let cmd_tx_b = CommandPublisher::create(&node_b, &b).unwrap();
    let mut rx_b = StateSubscriber::create(&node_b, &b).unwrap();
    // b's listener must not be woken by a's notifications either.
    let wake_b = Listener::create(&node_b, &b, ServiceKind::State).unwrap();

    for seq in 100..110 {
        tx_b.publish(&state(seq)).unwrap();
        cmd_tx_b.publish(&command(seq)).unwrap();
    }
    assert_eq!(rx_a.take_latest().unwrap(), None, "a saw b's state");
    assert_eq!(cmd_rx_a.take_latest().unwrap(), None, "a saw b's command");

    tx_a.publish_and_notify(&state(1)).unwrap();
    assert_eq!(rx_a.take_latest().unwrap().map(|s| s.seq), Some(1));
    assert_eq!(wake_b.try_wait().unwrap(), Wake::TimedOut, "b woken by a");
    assert_eq!(rx_b.take_latest().unwrap().map(|s| s.seq), Some(109));
    assert_eq!(rx_b.take_latest().unwrap(), None, "b saw a's state");
}

#[test]
fn a_second_publisher_or_subscriber_on_a_pairs_real_time_service_is_refused_naming_it() {
    let env = TestEnv::new("twopub");
    let pairing = Pairing(0x0000_00ab_cdef_0042);
    let rt = env.config.rt(pairing);
    let node = open_node(&env.config, "rtdrive-plant-twopub").unwrap();
    let _first = StatePublisher::create(&node, &rt).unwrap();
    let _reader = StateSubscriber::create(&node, &rt).unwrap();
    let err = match StatePublisher::create(&node, &rt) {
        Ok(_) => panic!("second state publisher was accepted"),
        Err(e) => e,
    };
    assert!(matches!(err, OpenError::Publisher { .. }), "{err:?}");
    let text = err.to_string();
    assert!(
        text.contains(&format!(
            "rtdrive/{}/rt/{pairing}/state",
            env.config.instance
        )),
        "{text}"
    );
    assert!(text.contains("ExceedsMaxSupportedPublishers"), "{text}");
    let err = match StateSubscriber::create(&node, &rt) {
        Ok(_) => panic!("second state subscriber was accepted"),
        Err(e) => e,
    };
    assert!(
        err.to_string().contains("ExceedsMaxSupportedSubscribers"),
        "{err}"
    );
    // The telemetry copy is another service: it takes publishers and readers of its own.
    let _telemetry = StatePublisher::create(&node, &env.config).unwrap();
    let _gateway = StateSubscriber::create(&node, &env.config).unwrap();
}

#[test]
fn subscriber_buffer_is_bounded_by_the_qos_table() {
    let env = TestEnv::new("buf");
    let node = open_node(&env.config, "rtdrive-bench-buf").unwrap();
    let max = qos::TELEMETRY_STATE.subscriber_max_buffer_size;
    let rx = StateSubscriber::builder(&node, &env.config)
        .buffer_size(max)
        .create()
        .unwrap();
    assert_eq!(rx.buffer_size(), max);
    let err = StateSubscriber::builder(&node, &env.config)
        .buffer_size(max + 1)
        .create()
        .err()
        .unwrap();
    assert!(matches!(err, OpenError::BufferSize { .. }), "{err:?}");
}

#[test]
fn qos_agrees_whichever_side_creates_the_service() {
    let env = TestEnv::new("order");
    // Subscriber side first for state, publisher side first for command, each with its
    // own node, as a controller and a plant started in either order.
    let controller = open_node(&env.config, "rtdrive-controller-order").unwrap();
    let mut state_rx = StateSubscriber::create(&controller, &env.config).unwrap();
    let plant = open_node(&env.config, "rtdrive-plant-order").unwrap();
    let cmd_rx_first = CommandSubscriber::create(&plant, &env.config);
    let state_tx = StatePublisher::create(&plant, &env.config).unwrap();
    let cmd_tx = CommandPublisher::create(&controller, &env.config).unwrap();
    let mut cmd_rx = cmd_rx_first.unwrap();

    state_tx.publish(&state(1)).unwrap();
    cmd_tx.publish(&command(1)).unwrap();
    assert_eq!(state_rx.take_latest().unwrap().map(|s| s.seq), Some(1));
    assert_eq!(cmd_rx.take_latest().unwrap().map(|c| c.seq), Some(1));
}

#[test]
fn lockstep_across_threads_each_with_its_own_node() {
    const N: u64 = 200;
    let env = TestEnv::new("threads");
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();

    std::thread::scope(|s| {
        let cfg = &env.config;
        // Controller: wait for a state, answer with a command.
        let controller = s.spawn(move || {
            let node = open_node(cfg, "rtdrive-controller-threads").unwrap();
            let mut state_rx = StateSubscriber::create(&node, cfg).unwrap();
            let wake = Listener::create(&node, cfg, ServiceKind::State).unwrap();
            let cmd_tx = CommandPublisher::create(&node, cfg).unwrap();
            ready_tx.send(()).unwrap();
            let mut answered = 0;
            while answered < N {
                wake.wait_timeout(std::time::Duration::from_secs(5))
                    .unwrap();
                while let Some(st) = state_rx.try_receive().unwrap() {
                    let mut c = command(st.seq);
                    c.answers_seq = st.seq;
                    cmd_tx.publish_and_notify(&c).unwrap();
                    answered += 1;
                }
            }
            answered
        });

        // Plant: publish a state, wait for its answer.
        let plant = s.spawn(move || {
            let node = open_node(cfg, "rtdrive-plant-threads").unwrap();
            let state_tx = StatePublisher::create(&node, cfg).unwrap();
            let mut cmd_rx = CommandSubscriber::create(&node, cfg).unwrap();
            let wake = Listener::create(&node, cfg, ServiceKind::Command).unwrap();
            ready_rx.recv().unwrap();
            for seq in 1..=N {
                state_tx.publish_and_notify(&state(seq)).unwrap();
                let answer = loop {
                    if let Some(c) = cmd_rx.take_latest().unwrap() {
                        break c;
                    }
                    wake.wait_timeout(std::time::Duration::from_secs(5))
                        .unwrap();
                };
                assert_eq!(answer.answers_seq, seq);
            }
            cmd_rx.stats()
        });

        assert_eq!(controller.join().unwrap(), N);
        let stats = plant.join().unwrap();
        assert_eq!(stats.received, N);
        assert_eq!(stats.missed, 0);
    });
}
