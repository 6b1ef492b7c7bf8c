//! A tiny transport floor: a few hundred messages in process (crossbeam),
//! between this test and the `bench` binary as peer process (iceoryx2 with
//! event wake-up, Unix socket), back to back and at 10 Hz for a few
//! periods. Checks counts, zero faults and the ordering of the quantiles;
//! no timing assertions.

use bench::floor::{FloorConfig, Measured, Mode, Variant, back_to_back, cadence, write_log};
use bench::iox::Wake;
use bench::payload::Kind;

fn check(m: &Measured, expected: u64) {
    let what = format!("{} {} {}", m.mode.name(), m.kind.name(), m.variant.name());
    assert_eq!(m.faults, 0, "{what}");
    for h in [&m.rtt, &m.hop] {
        assert_eq!(h.len(), expected, "{what}");
        let (p50, p99) = (h.value_at_quantile(0.5), h.value_at_quantile(0.99));
        assert!(h.min() <= p50 && p50 <= p99 && p99 <= h.max(), "{what}");
    }
    // One-way is a part of its round trip.
    assert!(m.hop.max() <= m.rtt.max(), "{what}");
}

#[test]
fn tiny_floor_counts_and_ordering() {
    let cfg = FloorConfig {
        rounds: 300,
        warmup: 20,
        max_run_s: 600.0,
        cadence_s: 0.3,
        peer_exe: env!("CARGO_BIN_EXE_bench").into(),
        kinds: vec![Kind::TrackListTypical],
        back_to_back: vec![Variant::Crossbeam, Variant::Iox(Wake::Event), Variant::Uds],
        cadence: vec![Variant::Crossbeam, Variant::Iox(Wake::Event)],
    };
    let b2b = back_to_back(&cfg).unwrap();
    assert_eq!(b2b.len(), 3);
    for m in &b2b {
        assert_eq!(m.mode, Mode::BackToBack);
        check(m, 300);
    }
    // 0.3 s: 3 periods recorded after the warm-up period.
    let hz = cadence(&cfg).unwrap();
    assert_eq!(hz.len(), 2);
    for m in &hz {
        assert_eq!(m.mode, Mode::Cadence10Hz);
        check(m, 3);
    }
    let log = std::env::temp_dir().join(format!("bench-floor-test-{}.hlog", std::process::id()));
    write_log(&log, &b2b).unwrap();
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains("back-to-back.tracklist-30.iceoryx2-event.hop"));
    let _ = std::fs::remove_file(&log);
}
