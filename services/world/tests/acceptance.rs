//! Acceptance tests of issue 2, items 3-5 (world stage): built-in mobility
//! invariants over whole runs for several seeds, determinism, the FCD
//! fixture made by real SUMO, broken FCD, and SUMO generation.

use std::path::PathBuf;

use ipc_types::{GroundTruthFrame, Validate};
use world::report::{self, Summary};
use world::{Mobility, World, WorldConfig};

const SEEDS: [u64; 4] = [1, 2, 3, 2024];

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn frames(cfg: &WorldConfig, seed: u64) -> Vec<Box<GroundTruthFrame>> {
    let mut w = World::new(cfg, seed).unwrap();
    let mut out = Vec::new();
    while let Some(f) = w.next_frame() {
        out.push(f);
    }
    assert!(w.next_frame().is_none());
    out
}

/// No two footprints in one lane overlap (wrap-aware on the ring), and every
/// centre is on the road.
fn check_frame(cfg: &WorldConfig, f: &GroundTruthFrame, ring: bool) {
    f.validate().unwrap();
    let l = cfg.road_length_m;
    for lane in 0..4u32 {
        let mut v: Vec<_> = f.vehicles().iter().filter(|v| v.lane == lane).collect();
        v.sort_by(|a, b| a.x.total_cmp(&b.x));
        for w in v.windows(2) {
            let gap = w[1].x - w[0].x - 0.5 * (w[0].length + w[1].length);
            assert!(
                gap > 0.0,
                "tick {} lane {lane}: ids {} and {} overlap (gap {gap})",
                f.header.tick,
                w[0].id,
                w[1].id
            );
        }
        if ring && v.len() >= 2 {
            let (first, last) = (v[0], v[v.len() - 1]);
            let gap = first.x + l - last.x - 0.5 * (first.length + last.length);
            assert!(
                gap > 0.0,
                "tick {} lane {lane}: overlap across the seam",
                f.header.tick
            );
        }
    }
    for v in f.vehicles() {
        assert!((0.0..l).contains(&v.x), "id {} x {}", v.id, v.x);
        assert!(
            (v.y - cfg.lane_y(v.lane)).abs() < 1e-9,
            "id {} y {} lane {}",
            v.id,
            v.y,
            v.lane
        );
        let dir_ok = if v.lane < 2 {
            v.heading == 0.0 && v.vx >= 0.0
        } else {
            v.heading == std::f64::consts::PI && v.vx <= 0.0
        };
        assert!(
            dir_ok,
            "id {} lane {} heading {} vx {}",
            v.id, v.lane, v.heading, v.vx
        );
    }
}

#[test]
fn builtin_runs_meet_the_acceptance_list() {
    let cfg = WorldConfig::default();
    for seed in SEEDS {
        let fs = frames(&cfg, seed);
        assert_eq!(fs.len(), 110);
        let ego = fs[0].ego_id;
        let ids0: Vec<u32> = fs[0].vehicles().iter().map(|v| v.id).collect();
        for (t, f) in fs.iter().enumerate() {
            assert_eq!(f.header.tick, t as u64);
            assert!((f.header.sim_time_s - t as f64 * 0.1).abs() < 1e-12);
            assert_eq!(f.ego_id, ego);
            check_frame(&cfg, f, true);
            let ids: Vec<u32> = f.vehicles().iter().map(|v| v.id).collect();
            assert_eq!(ids, ids0, "ids stable over the run");
            let egos: Vec<_> = f.vehicles().iter().filter(|v| v.is_ego()).collect();
            assert_eq!(egos.len(), 1);
            assert_eq!(egos[0].id, ego);
            assert!(egos[0].is_cav());
        }
        let mut w = World::new(&cfg, seed).unwrap();
        let (s, _) = report::run(&mut w, false);
        assert_summary(&s, seed);
        assert_eq!(s.ego.id, ego);
        let mut dedup = ids0.clone();
        dedup.dedup();
        assert_eq!(dedup.len(), ids0.len());
    }
}

fn assert_summary(s: &Summary, seed: u64) {
    assert!(
        (s.density_veh_per_km - 60.0).abs() <= 0.03 * 60.0,
        "seed {seed}: {s:?}"
    );
    assert!(
        s.lane_density_veh_per_km.iter().all(|&d| d > 0.0),
        "seed {seed}: {s:?}"
    );
    assert!(s.ego.lane == 1 || s.ego.lane == 2, "seed {seed}: {s:?}");
    assert!((1500.0..=3500.0).contains(&s.ego.x_m), "seed {seed}: {s:?}");
    assert!((s.cav_fraction - 0.5).abs() <= 0.05, "seed {seed}: {s:?}");
}

#[test]
fn long_runs_never_overlap_and_the_guard_is_not_needed() {
    // Whole-run invariant over a much longer stretch than one run.
    let cfg = WorldConfig::default();
    for seed in [5u64, 6] {
        let mut t = world::builtin::Traffic::new(&cfg, seed).unwrap();
        for _ in 0..3000 {
            t.tick();
        }
        assert_eq!(t.guard_events, 0, "seed {seed}");
        assert!(t.lane_changes > 0);
    }
}

#[test]
fn ego_lane_and_cav_draws_vary_with_seed() {
    let cfg = WorldConfig::default();
    let mut lanes = std::collections::BTreeSet::new();
    let mut egos = std::collections::BTreeSet::new();
    for seed in 10..22u64 {
        let mut w = World::new(&cfg, seed).unwrap();
        let (s, _) = report::run(&mut w, false);
        assert_summary(&s, seed);
        lanes.insert(s.ego.lane);
        egos.insert(s.ego.id);
    }
    // P(all 12 on one lane) = 2 * 2^-12 if the lanes are equally likely.
    assert_eq!(lanes.len(), 2, "{lanes:?}");
    assert!(egos.len() >= 10);
}

#[test]
fn same_seed_same_trace_bytes() {
    let cfg = WorldConfig::default();
    let a = report::run(&mut World::new(&cfg, 9).unwrap(), true)
        .1
        .unwrap();
    let b = report::run(&mut World::new(&cfg, 9).unwrap(), true)
        .1
        .unwrap();
    assert_eq!(a, b);
    let c = report::run(&mut World::new(&cfg, 10).unwrap(), true)
        .1
        .unwrap();
    assert_ne!(a, c);
    assert!(a.starts_with(report::TRACE_HEADER));
    assert_eq!(a.lines().count(), 1 + 110 * 300);
}

#[test]
fn warmup_reaches_steady_speeds() {
    // Criterion (docs/world.md): the ensemble mean speed of the 11 s after
    // the 120 s warm-up is within 3 % of the ensemble mean speed at 600 s.
    // Measured: 27.06 vs 26.45 m/s (2.3 %) over these seeds; single 11 s
    // windows fluctuate by about +-0.5 m/s, and platoons behind slow
    // vehicles keep coarsening slowly on the ring (a documented limit).
    let cfg = WorldConfig::default();
    let window = |t: &mut world::builtin::Traffic| {
        let mut m = 0.0;
        for _ in 0..110 {
            t.tick();
            m += t.mean_speed() / 110.0;
        }
        m
    };
    let (mut early, mut late) = (0.0, 0.0);
    let seeds = [1u64, 2, 3, 4];
    for seed in seeds {
        let mut a = world::builtin::Traffic::new(&cfg, seed).unwrap();
        a.advance(cfg.mobility_warmup_s);
        early += window(&mut a) / seeds.len() as f64;
        a.advance(600.0 - a.time_s());
        late += window(&mut a) / seeds.len() as f64;
    }
    assert!((early - late).abs() / late < 0.03, "{early} vs {late}");
}

/// The FCD fixture's path, as `mobility = "fcd:PATH"` names it.
fn fixture_path() -> String {
    fixture("hw1km_fcd.xml").display().to_string()
}

fn fixture_cfg() -> WorldConfig {
    WorldConfig {
        road_length_m: 1000.0,
        ego_x_min_m: 300.0,
        ego_x_max_m: 700.0,
        sensing_warmup_s: 0.2,
        record_s: 0.8,
        mobility: Mobility::Fcd(fixture_path()),
        ..WorldConfig::default()
    }
}

#[test]
fn fcd_fixture_counts_positions_sizes() {
    let xml = std::fs::read_to_string(fixture("hw1km_fcd.xml")).unwrap();
    // Hand-count from the XML.
    let steps = xml.matches("<timestep").count();
    let rows = xml.matches("<vehicle ").count();
    assert_eq!(steps, 10);
    let fcd = world::sumo::read_fcd_file(&fixture_cfg(), &fixture_path()).unwrap();
    assert_eq!(fcd.steps.len(), steps);
    assert_eq!(
        fcd.steps.iter().map(|s| s.vehicles.len()).sum::<usize>(),
        rows
    );
    // First vehicle row of the file against its attributes.
    let first = xml
        .lines()
        .find(|l| l.trim_start().starts_with("<vehicle "))
        .unwrap();
    let attr = |name: &str| -> String {
        let k = format!(" {name}=\"");
        let i = first.find(&k).unwrap() + k.len();
        first[i..].split('"').next().unwrap().to_string()
    };
    let (x, y, angle): (f64, f64, f64) = (
        attr("x").parse().unwrap(),
        attr("y").parse().unwrap(),
        attr("angle").parse().unwrap(),
    );
    let size = if attr("type") == "truck" {
        (12.0, 2.5)
    } else {
        (4.5, 1.8)
    };
    let v = fcd.steps[0].vehicles[0];
    assert_eq!((v.length, v.width), size);
    let h = (90.0 - angle).to_radians();
    assert!((v.x - (x - 0.5 * size.0 * h.cos())).abs() < 1e-9);
    assert!((v.y - (y - 0.5 * size.0 * h.sin())).abs() < 1e-9);
    assert_eq!(fcd.sumo_ids[0], attr("id"));

    // Sizes from the route file's vTypes agree with the defaults.
    let mut cfg = fixture_cfg();
    cfg.sumo.route_file = fixture("hw1km.rou.xml").display().to_string();
    cfg.sumo.car_size = world::Size {
        length: 1.0,
        width: 1.0,
    };
    let via_vtypes = world::sumo::read_fcd_file(&cfg, &fixture_path()).unwrap();
    assert_eq!(via_vtypes, fcd);

    // As a World: 10 frames, lanes and positions valid, trucks flagged.
    let fcfg = fixture_cfg();
    let fs = frames(&fcfg, 1);
    assert_eq!(fs.len(), 10);
    let mut trucks = 0;
    for (f, s) in fs.iter().zip(&fcd.steps) {
        assert_eq!(f.count as usize, s.vehicles.len());
        check_frame(&fcfg, f, false);
        trucks += f.vehicles().iter().filter(|v| v.is_truck()).count();
    }
    assert_eq!(trucks, xml.matches("type=\"truck\"").count());
    let e = fs[2].vehicles().iter().find(|v| v.is_ego()).unwrap();
    assert!((e.lane == 1 || e.lane == 2) && (300.0..=700.0).contains(&e.x));
}

#[test]
fn broken_fcd_names_line_and_attribute() {
    let xml = std::fs::read_to_string(fixture("hw1km_fcd.xml")).unwrap();
    let d = tempfile::tempdir().unwrap();
    let cfg = fixture_cfg();
    let try_doc = |name: &str, doc: &str| -> String {
        let p = d.path().join(name);
        std::fs::write(&p, doc).unwrap();
        let mut c = cfg.clone();
        c.mobility = Mobility::Fcd(p.display().to_string());
        World::new(&c, 1).unwrap_err().to_string()
    };
    let e = try_doc("cut.xml", &xml[..xml.len() * 2 / 3]);
    assert!(e.contains("line ") && e.contains("truncated"), "{e}");
    // Line of the 5th vehicle row, 1-based.
    let (n, line) = xml
        .lines()
        .enumerate()
        .filter(|(_, l)| l.contains("<vehicle "))
        .nth(4)
        .unwrap();
    let mut lines: Vec<String> = xml.lines().map(String::from).collect();
    lines[n] = line.replacen(" speed=\"", " sped=\"", 1);
    let e = try_doc("missing.xml", &lines.join("\n"));
    assert!(
        e.contains(&format!("line {}", n + 1)) && e.contains("`speed`"),
        "{e}"
    );
    lines[n] = line.replacen(" y=\"", " y=\"1.2.3", 1);
    let e = try_doc("nan.xml", &lines.join("\n"));
    assert!(
        e.contains(&format!("line {}", n + 1))
            && e.contains("`y`")
            && e.contains("not a finite number"),
        "{e}"
    );
}

#[test]
fn fcd_too_short_for_the_run_is_an_error() {
    let mut cfg = fixture_cfg();
    cfg.record_s = 10.0;
    let e = World::new(&cfg, 1).unwrap_err().to_string();
    assert!(e.contains("10 timesteps") && e.contains("needs 102"), "{e}");
}

#[test]
fn sumo_generation_runs_real_sumo() {
    let cfg = WorldConfig {
        mobility: Mobility::Sumo,
        road_length_m: 1000.0,
        ego_x_min_m: 300.0,
        ego_x_max_m: 700.0,
        sumo: world::config::SumoConfig {
            warmup_s: 60.0,
            ..Default::default()
        },
        ..WorldConfig::default()
    };
    if !world::sumo::available(&cfg) {
        let e = World::new(&cfg, 1).unwrap_err().to_string();
        panic!(
            "SUMO is not installed, so generation cannot be tested ({e}); {}",
            world::sumo::INSTALL_HINT
        );
    }
    let a = frames(&cfg, 3);
    assert_eq!(a.len(), 110);
    for f in &a {
        check_frame(&cfg, f, false);
    }
    let mean = a.iter().map(|f| f.count as f64).sum::<f64>() / a.len() as f64;
    // 60 veh/km on 1 km; SUMO's open road fluctuates, so a loose bound.
    assert!((35.0..=85.0).contains(&mean), "{mean}");
    let b = frames(&cfg, 3);
    assert_eq!(a, b, "same seed, same SUMO window");
}

#[test]
fn missing_sumo_is_a_clear_error() {
    let mut cfg = WorldConfig {
        mobility: Mobility::Sumo,
        ..WorldConfig::default()
    };
    cfg.sumo.sumo_binary = "/nonexistent/sumo".into();
    let e = World::new(&cfg, 1).unwrap_err().to_string();
    assert!(
        e.contains("/nonexistent/sumo")
            && e.contains("apt-get install -y sumo sumo-tools")
            && e.contains("SUMO_HOME"),
        "{e}"
    );
}
