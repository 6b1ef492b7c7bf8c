//! Transport behaviour inside one process: two endpoints (nodes) of one
//! run on one thread, each test under its own prefix (parallel-safe).

mod common;

use std::time::Duration;

use common::{RunGuard, fill_ground_truth, fill_track_list};
use ipc_types::{GroundTruthFrame, PROTOCOL_VERSION, Stage, TrackList, ValidationError, services};
use transport::{
    Endpoint, RunConfig, ServiceLimits, WaitOutcome, Waiter, now_ns, remaining_files, remove_run,
    topic_limits,
};

fn topic(run: &RunConfig, t: &str) -> String {
    services::service_name(&run.prefix, t)
}

#[test]
fn normal_end_leaves_only_the_domain_segment_and_remove_run_clears_it() {
    let run = RunConfig::unique("files");
    let _g = RunGuard(run.clone());
    {
        let a = Endpoint::new(&run, "a").unwrap();
        let b = Endpoint::new(&run, "b").unwrap();
        let name = topic(&run, services::GROUND_TRUTH);
        let limits = topic_limits(services::GROUND_TRUTH);
        let mut p = a
            .publisher::<GroundTruthFrame>(&name, &limits, Some(Stage::World))
            .unwrap();
        let mut s = b.subscriber::<GroundTruthFrame>(&name, &limits).unwrap();
        let before = now_ns();
        assert_eq!(p.publish_with(|m| fill_ground_truth(m, 1, 10)).unwrap(), 0);
        let r = s.receive().unwrap().expect("a sample");
        assert_eq!((r.header.tick, r.count, r.header.sequence), (1, 10, 0));
        assert!(r.header.stamp(Stage::World).publish_ns >= before);
        assert!(r.received_ns() >= r.header.stamp(Stage::World).publish_ns);
        let files = remaining_files(&run).unwrap();
        // Node details, monitors, service configs, the event socket, data
        // segments and connections: all carry the prefix.
        assert!(files.len() > 10, "{files:#?}");
        for f in &files {
            let name = f.file_name().unwrap().to_string_lossy();
            assert!(name.starts_with(&run.prefix), "{}", f.display());
        }
        assert!(files.iter().any(|f| f.starts_with("/dev/shm")));
    }
    // Every port and node dropped: iceoryx2 removed all but the domain's
    // global management segment.
    let left = remaining_files(&run).unwrap();
    assert!(
        left.iter()
            .all(|f| f.to_string_lossy().ends_with(".global_mgmt")),
        "left after a normal end: {left:#?}"
    );
    let report = remove_run(&run).unwrap();
    assert_eq!(report.alive_nodes, 0);
    assert_eq!(
        remaining_files(&run).unwrap(),
        Vec::<std::path::PathBuf>::new()
    );
    assert!(!run.root.exists());
}

#[test]
fn remove_run_refuses_while_a_node_is_alive() {
    let run = RunConfig::unique("alive");
    let _g = RunGuard(run.clone());
    let e = Endpoint::new(&run, "alive").unwrap();
    let err = remove_run(&run).unwrap_err();
    assert!(err.to_string().contains("still alive"), "{err}");
    assert!(!remaining_files(&run).unwrap().is_empty());
    drop(e);
    remove_run(&run).unwrap();
    assert!(remaining_files(&run).unwrap().is_empty());
}

#[test]
fn garbage_is_rejected_and_counted() {
    let run = RunConfig::unique("garbage");
    let _g = RunGuard(run.clone());
    let a = Endpoint::new(&run, "a").unwrap();
    let name = topic(&run, services::EGO_TRACKS);
    let limits = topic_limits(services::EGO_TRACKS);
    let mut p = a
        .publisher::<TrackList>(&name, &limits, Some(Stage::Sensing))
        .unwrap();
    let mut s = a.subscriber::<TrackList>(&name, &limits).unwrap();

    p.publish_with(|m| fill_track_list(m, 0, 3)).unwrap();
    p.publish_with(|m| {
        fill_track_list(m, 1, 3);
        m.tracks[1].state[0] = f64::NAN;
    })
    .unwrap();
    p.publish_with(|m| {
        fill_track_list(m, 2, 3);
        m.count = 257;
    })
    .unwrap();
    p.publish_with(|m| {
        fill_track_list(m, 3, 3);
        m.header.version = PROTOCOL_VERSION + 1;
    })
    .unwrap();
    p.publish_with(|_| {}).unwrap(); // never filled: all zero, version 0
    p.publish_with(|m| fill_track_list(m, 5, 2)).unwrap();

    let mut ticks = Vec::new();
    while let Some(r) = s.receive().unwrap() {
        ticks.push(r.header.tick);
        // What the stage sees has passed validation.
        assert_eq!(ipc_types::Validate::validate(&*r), Ok(()));
    }
    assert_eq!(ticks, vec![0, 5]);
    let st = s.stats();
    assert_eq!(
        (st.received, st.rejected, st.gaps, st.out_of_order),
        (6, 4, 0, 0)
    );
    assert!(matches!(
        st.last_rejection,
        Some(ValidationError::Version { found: 0, .. })
    ));

    // Each kind is reported as such.
    let mut one = |f: &dyn Fn(&mut TrackList)| {
        p.publish_with(|m| f(m)).unwrap();
        assert!(s.receive().unwrap().is_none());
        s.stats().last_rejection.clone().unwrap()
    };
    assert!(matches!(
        one(&|m| {
            fill_track_list(m, 6, 3);
            m.tracks[2].cov[0] = f64::NAN;
        }),
        ValidationError::NonFinite { .. }
    ));
    assert!(matches!(
        one(&|m| {
            fill_track_list(m, 7, 3);
            m.count = u32::MAX;
        }),
        ValidationError::CountOverCapacity { .. }
    ));
    assert!(matches!(
        one(&|m| {
            fill_track_list(m, 8, 3);
            m.header.version = 99;
        }),
        ValidationError::Version { found: 99, .. }
    ));
    assert_eq!(s.stats().rejected, 7);
}

#[test]
fn overflow_shows_as_a_sequence_gap() {
    let run = RunConfig::unique("gap");
    let _g = RunGuard(run.clone());
    let a = Endpoint::new(&run, "a").unwrap();
    let name = topic(&run, "small");
    let limits = ServiceLimits {
        subscriber_max_buffer_size: 3,
        ..ServiceLimits::default()
    };
    let mut p = a
        .publisher::<GroundTruthFrame>(&name, &limits, None)
        .unwrap();
    let mut s = a.subscriber::<GroundTruthFrame>(&name, &limits).unwrap();
    p.publish_with(|m| fill_ground_truth(m, 0, 1)).unwrap();
    assert_eq!(s.receive().unwrap().unwrap().header.sequence, 0);
    // 10 more into a buffer of 3: the 7 oldest are overwritten (safe overflow).
    for t in 1..=10 {
        p.publish_with(|m| fill_ground_truth(m, t, 1)).unwrap();
    }
    let mut seqs = Vec::new();
    while let Some(r) = s.receive().unwrap() {
        seqs.push(r.header.sequence);
    }
    assert_eq!(seqs, vec![8, 9, 10]);
    assert_eq!(s.stats().gaps, 7);
    assert_eq!(s.stats().missed_before_first, 0);
}

#[test]
fn mismatched_limits_fail_with_the_service_name() {
    let run = RunConfig::unique("qos");
    let _g = RunGuard(run.clone());
    let a = Endpoint::new(&run, "a").unwrap();
    let name = topic(&run, services::FUSED);
    let small = ServiceLimits::default();
    let _svc = a.service::<GroundTruthFrame>(&name, &small).unwrap();
    // The creator's QoS wins: asking for more subscribers than it allows fails.
    let big = ServiceLimits {
        max_subscribers: 64,
        max_listeners: 64,
        ..small
    };
    let err = a.service::<GroundTruthFrame>(&name, &big).unwrap_err();
    assert!(err.to_string().contains(&name), "{err}");
    // Another payload type under the same name fails too.
    assert!(a.service::<TrackList>(&name, &small).is_err());
}

#[test]
fn waiter_wakes_on_publish_and_times_out() {
    let run = RunConfig::unique("wait");
    let _g = RunGuard(run.clone());
    let (tx, rx) = std::sync::mpsc::channel::<u64>();
    let prefix_run = run.clone();
    let a = Endpoint::new(&run, "sub").unwrap();
    let gt_name = topic(&run, services::GROUND_TRUTH);
    let tl_name = topic(&run, services::EGO_TRACKS);
    let mut gt = a
        .subscriber::<GroundTruthFrame>(&gt_name, &topic_limits(services::GROUND_TRUTH))
        .unwrap();
    let mut tl = a
        .subscriber::<TrackList>(&tl_name, &topic_limits(services::EGO_TRACKS))
        .unwrap();
    let waiter = Waiter::new(false).unwrap();

    // Nothing published: times out, after (at least) the timeout.
    let t0 = now_ns();
    let out = waiter.wait(&[&gt, &tl], Duration::from_millis(50)).unwrap();
    assert_eq!(out, WaitOutcome::Timeout);
    assert!(now_ns() - t0 >= 50_000_000);
    // An absolute deadline in the past returns at once.
    assert_eq!(
        waiter.wait_until(&[&gt, &tl], 0).unwrap(),
        WaitOutcome::Timeout
    );

    // A publisher on another thread (its own node: ports are not Send)
    // publishes a track list after a pause; the waiter, blocked with a long
    // timeout, wakes for it and reports the right subscriber.
    let publisher = std::thread::spawn(move || {
        let b = Endpoint::new(&prefix_run, "pub").unwrap();
        let mut p = b
            .publisher::<TrackList>(
                &tl_name,
                &topic_limits(services::EGO_TRACKS),
                Some(Stage::Sensing),
            )
            .unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let sent = now_ns();
        p.publish_with(|m| fill_track_list(m, 42, 2)).unwrap();
        tx.send(sent).unwrap();
        // Keep the publisher (and its sample) alive until the reader is done.
        std::thread::sleep(Duration::from_millis(300));
    });
    let out = waiter.wait(&[&gt, &tl], Duration::from_secs(20)).unwrap();
    let woke = now_ns();
    let sent = rx.recv().unwrap();
    let WaitOutcome::Ready(ready) = out else {
        panic!("expected Ready, got {out:?}")
    };
    assert!(!ready.contains(0) && ready.contains(1), "{ready:?}");
    assert!(woke >= sent);
    assert_eq!(tl.receive().unwrap().unwrap().header.tick, 42);
    assert!(gt.receive().unwrap().is_none());
    // Drained: the next wait sleeps again until its timeout.
    assert_eq!(
        waiter.wait(&[&gt, &tl], Duration::from_millis(20)).unwrap(),
        WaitOutcome::Timeout
    );
    publisher.join().unwrap();
}

#[test]
fn single_subscriber_wait_wakes_on_publish_and_times_out() {
    let run = RunConfig::unique("swait");
    let _g = RunGuard(run.clone());
    let a = Endpoint::new(&run, "sub").unwrap();
    let name = topic(&run, services::FUSED);
    let mut s = a
        .subscriber::<TrackList>(&name, &topic_limits(services::FUSED))
        .unwrap();
    let t0 = now_ns();
    assert!(!s.wait(Duration::from_millis(30)).unwrap());
    assert!(now_ns() - t0 >= 30_000_000);
    let pub_run = run.clone();
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    let name2 = name.clone();
    let t = std::thread::spawn(move || {
        let b = Endpoint::new(&pub_run, "pub").unwrap();
        let mut p = b
            .publisher::<TrackList>(&name2, &topic_limits(services::FUSED), None)
            .unwrap();
        std::thread::sleep(Duration::from_millis(50));
        p.publish_with(|m| fill_track_list(m, 9, 1)).unwrap();
        rx.recv().unwrap();
    });
    assert!(s.wait(Duration::from_secs(20)).unwrap());
    assert_eq!(s.receive().unwrap().unwrap().header.tick, 9);
    assert!(!s.wait(Duration::from_millis(10)).unwrap());
    tx.send(()).unwrap();
    t.join().unwrap();
}

/// A wake-up service: a notification sent before the wait ends it at once
/// (nothing is lost while the listener is busy), several notifications are
/// consumed by one wait, and without one the wait ends at its deadline.
#[test]
fn wake_services_wake_once_and_lose_nothing() {
    let run = transport::RunConfig::unique("wake");
    let ep = transport::Endpoint::new(&run, "w").unwrap();
    let svc = ep
        .wake(&format!("{}/wake/x", run.prefix), &transport::wake_limits())
        .unwrap();
    let listener = svc.listener().unwrap();
    let a = svc.notifier().unwrap();
    let b = svc.notifier().unwrap();
    let soon = || transport::now_ns() + 20_000_000;
    assert!(
        !listener.wait_until(soon()).unwrap(),
        "nothing sent: timeout"
    );
    a.notify().unwrap();
    b.notify().unwrap();
    assert!(listener.wait_until(soon()).unwrap());
    assert!(
        !listener.wait_until(soon()).unwrap(),
        "both notifications were consumed by the first wait"
    );
    drop((a, b, listener, svc, ep));
    transport::remove_run(&run).unwrap();
}
