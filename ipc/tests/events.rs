//! Event wake-ups between threads.

mod common;

use std::time::Duration;

use common::TestEnv;
use rtdrive_ipc::*;

#[test]
fn notify_on_one_thread_wakes_wait_timeout_on_another() {
    let env = TestEnv::new("wake");
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    std::thread::scope(|s| {
        let cfg = &env.config;
        let waiter = s.spawn(move || {
            let node = open_node(cfg, "rtdrive-plant-wake").unwrap();
            let listener = Listener::create(&node, cfg, ServiceKind::Command).unwrap();
            ready_tx.send(()).unwrap();
            listener.wait_timeout(Duration::from_secs(10)).unwrap()
        });
        let node = open_node(cfg, "rtdrive-controller-wake").unwrap();
        let notifier = Notifier::create(&node, cfg, ServiceKind::Command).unwrap();
        ready_rx.recv().unwrap();
        assert_eq!(notifier.notify().unwrap(), 1, "one listener notified");
        let wake = waiter.join().unwrap();
        assert!(wake.is_notified(), "{wake:?}");
    });
}

#[test]
fn wait_timeout_without_notification_times_out() {
    let env = TestEnv::new("timeout");
    let node = open_node(&env.config, "rtdrive-plant-timeout").unwrap();
    let listener = Listener::create(&node, &env.config, ServiceKind::State).unwrap();
    // A notifier exists but stays silent.
    let _notifier = Notifier::create(&node, &env.config, ServiceKind::State).unwrap();
    assert_eq!(
        listener.wait_timeout(Duration::from_millis(20)).unwrap(),
        Wake::TimedOut
    );
    assert_eq!(listener.try_wait().unwrap(), Wake::TimedOut);
}

#[test]
fn notifications_are_counted_and_consumed_by_one_wait() {
    let env = TestEnv::new("count");
    let node = open_node(&env.config, "rtdrive-plant-count").unwrap();
    let listener = Listener::create(&node, &env.config, ServiceKind::State).unwrap();
    let publisher = StatePublisher::create(&node, &env.config).unwrap();
    for _ in 0..3 {
        publisher.notify().unwrap();
    }
    assert!(listener.try_wait().unwrap().is_notified());
    assert_eq!(listener.try_wait().unwrap(), Wake::TimedOut);
}

#[test]
fn publisher_without_notifier_reports_it() {
    let env = TestEnv::new("nonotif");
    let node = open_node(&env.config, "rtdrive-plant-nonotif").unwrap();
    let publisher = StatePublisher::builder(&node, &env.config)
        .notifier(false)
        .create()
        .unwrap();
    let err = publisher.notify().unwrap_err();
    assert!(matches!(err, NotifyError::NoNotifier { .. }));
    assert!(err.to_string().contains("/state"), "{err}");
}
