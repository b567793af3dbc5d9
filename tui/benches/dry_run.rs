//! Benchmarks of the knee dry-run (issue: foundation). Prints medians over
//! several runs, measured in one process run:
//!
//! 1. dry-run speed of `knee_progressive_stretch.rhai` with recording on,
//!    in simulated seconds per wall second (target ≥ 5,000×);
//! 2. the same controller and body stepped bare, without the engine, with the
//!    same recorder thread and 100 Hz rows — the engine/bare ratio (target ≤ 1.5×);
//!    and, to tell the engine's costs apart, its control loop alone (the same
//!    ramps as the bare loop, stepped as the script host steps it, no script).
//!    1 and 2 run in interleaved rounds, and each ratio is the median of the
//!    rounds' ratios;
//! 3. the cost of one script-rate `wait_until` condition evaluation;
//! 4. what a session costs besides its ticks (start-up and finish).
//!
//! `cargo bench -p thera --bench dry_run -- speed` runs 1 and 2 only,
//! `-- fixed` 4 only.

use std::path::{Path, PathBuf};
use std::thread::JoinHandle;

use crossbeam::channel::{bounded, Sender};
use thera_devices::knee::body::KneeBody;
use thera_devices::knee::controller::KneeController;
use thera_devices::knee::{self, SPEC};
use thera_devices::SimRegistry;
use thera_engine::clock::Stopwatch;
use thera_engine::control::{Command, ControlLoop, Slot};
use thera_engine::device::{Controller, Notices, Plant, Registry, TickIo};
use thera_engine::envelope::Envelope;
use thera_engine::event::{EventKind, ModeChange, Origin, PrimitiveStart};
use thera_engine::patient::PatientProfile;
use thera_engine::prepare::SessionOptions;
use thera_engine::record;
use thera_engine::rows::{RecordMsg, RowPool};
use thera_engine::session::{run_session, SessionControls};
use thera_engine::spec::SessionDevices;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// The smallest and the largest of `v`.
fn range(v: &[f64]) -> (f64, f64) {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (lo, hi)
}

fn scratch() -> PathBuf {
    let d = std::env::temp_dir().join(format!("thera-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn stiff_knee() -> PatientProfile {
    PatientProfile::load(&root().join("protocols/patients/stiff_knee.toml")).expect("patient")
}

/// The recorder thread a knee session has, with its row pool (10 s blocks
/// of 100 Hz rows, as in a dry-run).
fn knee_recorder(
    dir: &Path,
) -> (
    Sender<RecordMsg>,
    RowPool,
    JoinHandle<std::io::Result<record::RecorderStats>>,
) {
    let layout = SessionDevices {
        devices: vec![("knee".into(), &SPEC)],
    };
    let (tx, rx) = bounded::<RecordMsg>(4096);
    let width = SPEC.telemetry_len();
    let pool = RowPool::new(
        width,
        RowPool::rows_within(100.0, thera_engine::rows::VIRTUAL_BLOCK_S, width),
        8,
    );
    let recycle = pool.recycler();
    let dir = dir.to_path_buf();
    let rec =
        std::thread::spawn(move || record::run_recorder(&dir, layout, rx, Some(recycle), None));
    (tx, pool, rec)
}

/// One dry-run; returns (simulated s, wall s).
fn dry_run(protocol: &str, sets: &[(&str, f64)]) -> (f64, f64) {
    let mut o = SessionOptions::new(root().join("protocols").join(protocol));
    o.patient = stiff_knee();
    o.out_root = Some(scratch());
    for (k, v) in sets {
        o.sets.insert(k.to_string(), *v);
    }
    let w = Stopwatch::start();
    let r = run_session(&o, &SimRegistry, &SessionControls::default(), None).expect("session");
    let wall = w.elapsed_s();
    let _ = std::fs::remove_dir_all(scratch());
    (r.report.duration_s, wall)
}

/// The bare loop: the knee controller and body for `sim_s` seconds with the
/// same ramps as the stretch protocol, rows to the same recorder thread.
fn bare(sim_s: f64) -> f64 {
    let dir = scratch();
    std::fs::create_dir_all(&dir).expect("dir");
    let (tx, pool, rec) = knee_recorder(&dir);
    let mut block = pool.take(true).expect("block");
    let profile = stiff_knee();
    let mut plant = KneeBody::from_profile(&profile, 1).expect("body");
    let mut ctl = KneeController::new();
    let mut env = Envelope::hardware(&SPEC);
    env.narrow(0, 0.0, 95.0).expect("narrow");
    let params: Vec<f64> = SPEC.params.iter().map(|p| p.default).collect();
    let mut sensors = [0.0; 8];
    let mut tel = [0.0; 16];
    let mut cmd = [0.0; 1];
    let mut notices = Notices::default();
    let dt = 1e-3;
    let n = (sim_s / dt) as u64;
    let w = Stopwatch::start();
    ctl.set_mode(knee::mode::POSITION, &tel);
    let mut target = 20.0;
    for k in 0..n {
        let t = k as f64 * dt;
        if k % 26_000 == 0 {
            ctl.start_primitive(0, &[target, 6.0], &tel);
            target += 5.0;
        }
        plant.sense(&mut sensors[..5]);
        let mut io = TickIo {
            t,
            dt,
            sensors: &sensors[..5],
            params: &params,
            mode: knee::mode::POSITION,
            envelope: &env,
            telemetry: &mut tel[..SPEC.channels.len()],
            command: &mut cmd,
            notices: &mut notices,
        };
        ctl.update(&mut io);
        cmd[0] = cmd[0].clamp(-40.0, 40.0);
        tel[SPEC.channels.len()] = cmd[0];
        plant.actuate(&cmd, dt);
        if k % 10 == 0 {
            block.push(t, [&tel[..SPEC.telemetry_len()]]);
            if block.is_full() {
                let full = std::mem::replace(&mut block, pool.take(true).expect("block"));
                let _ = tx.send(RecordMsg::Rows(full));
            }
        }
    }
    let _ = tx.send(RecordMsg::Rows(block));
    let _ = tx.send(RecordMsg::Finish);
    let _ = rec.join();
    let wall = w.elapsed_s();
    let _ = std::fs::remove_dir_all(&dir);
    wall
}

/// The control loop alone: the engine's tick (supervisor, rows, snapshots
/// every 10 ms) with the same ramps as [`bare`], but no script host.
fn loop_only(sim_s: f64) -> f64 {
    let dir = scratch();
    std::fs::create_dir_all(&dir).expect("dir");
    let (tx, pool, rec) = knee_recorder(&dir);
    let profile = stiff_knee();
    let parts = SimRegistry
        .build_simulated("knee", &profile, 1)
        .expect("knee");
    let mut env = Envelope::hardware(&SPEC);
    env.narrow(0, 0.0, 95.0).expect("narrow");
    let slot = Slot::new(
        "knee".into(),
        &knee::KNEE,
        parts.controller,
        parts.plant,
        env,
    );
    let mut control = ControlLoop::new(vec![slot], 1000.0, 10, (tx, pool), true, 1e9);
    let w = Stopwatch::start();
    control.apply(
        1,
        Command::SetMode(ModeChange {
            device: 0,
            mode: knee::mode::POSITION,
            by: Origin::Script,
        }),
    );
    let mut snap = control.snapshot();
    let mut target = 20.0;
    let mut seq = 2;
    let steps = (sim_s / 0.01) as u64;
    for k in 0..steps {
        if k % 2_600 == 0 {
            let mut args = [0.0; 4];
            args[0] = target;
            args[1] = 6.0;
            control.apply(
                seq,
                Command::Primitive(PrimitiveStart {
                    device: 0,
                    primitive: 0,
                    args,
                    n: 2,
                }),
            );
            seq += 1;
            target += 5.0;
        }
        control.run_until(control.t() + 0.01);
        control.snapshot_into(&mut snap);
    }
    control.emit(EventKind::SessionEnd {
        outcome: "completed".into(),
        detail: String::new(),
    });
    drop(control);
    let _ = rec.join();
    let wall = w.elapsed_s();
    let _ = std::fs::remove_dir_all(&dir);
    wall
}

fn main() {
    let runs = 7;
    // `cargo bench --bench dry_run -- speed` runs parts 1 and 2 only (for
    // profiling); `-- fixed` part 4 only.
    let speed_only = std::env::args().any(|a| a == "speed");
    if std::env::args().any(|a| a == "fixed") {
        return session_fixed_cost(21);
    }
    // 1 and 2. The dry-run, the bare loop and the loop alone, in interleaved
    // rounds: the machine's speed drifts by ±10 % over minutes, and a ratio
    // of runs made in the same seconds is not moved by that drift.
    let mut speeds = Vec::new();
    let (mut engine, mut bares, mut loops) = (Vec::new(), Vec::new(), Vec::new());
    let (mut engine_ratio, mut loop_ratio) = (Vec::new(), Vec::new());
    let mut sim = 0.0;
    for _ in 0..runs {
        let (s, w) = dry_run("knee_progressive_stretch.rhai", &[]);
        sim = s;
        let b = bare(sim);
        let l = loop_only(sim);
        speeds.push(s / w);
        engine_ratio.push(w / b);
        loop_ratio.push(l / b);
        engine.push(w);
        bares.push(b);
        loops.push(l);
    }
    let spread = |v: &[f64]| {
        let (lo, hi) = range(v);
        format!("{lo:.2}–{hi:.2}")
    };
    println!(
        "dry-run knee_progressive_stretch (stiff knee, recording on): {sim:.1} s simulated, median {:.4} s wall, {:.0}x real time",
        median(engine.clone()),
        median(speeds)
    );
    let bare_wall = median(bares);
    println!(
        "bare controller + body, same recording: median {bare_wall:.4} s wall, {:.0}x; engine/bare = {:.2} (median of {runs} rounds, {})",
        sim / bare_wall,
        median(engine_ratio.clone()),
        spread(&engine_ratio)
    );
    println!(
        "control loop alone (no script host), same recording: median {:.4} s wall; loop/bare = {:.2} ({})",
        median(loops),
        median(loop_ratio.clone()),
        spread(&loop_ratio)
    );
    if speed_only {
        return;
    }
    // 3. wait_until condition cost: the same session with a condition that
    // never holds versus a plain wait, divided by the evaluations (100 Hz).
    // The common shape is evaluated natively; one calling a script function
    // goes through Rhai.
    let hold = 3000.0;
    for (what, cond) in [
        ("native", "wait_until(|| knee.torque > 1000.0, T);"),
        (
            "through Rhai",
            "fn limit() { 1000.0 }\nwait_until(|| knee.torque > limit(), T);",
        ),
    ] {
        let mut per_eval = Vec::new();
        for _ in 0..runs {
            let (_, w_wait) = dry_run_inline("wait(T);", hold);
            let (_, w_until) = dry_run_inline(cond, hold);
            per_eval.push((w_until - w_wait) / (hold * 100.0));
        }
        // Each figure is the difference of two whole runs, so the machine's
        // drift between them shows as spread; a cost within it is not resolved.
        let (lo, hi) = range(&per_eval);
        let (lo, hi) = (lo * 1e6, hi * 1e6);
        let m = median(per_eval) * 1e6;
        if lo <= 0.0 {
            println!(
                "one wait_until condition evaluation ({what}): below this measurement's resolution \
                 (median {m:.2} us, runs from {lo:.2} to {hi:.2} us)"
            );
        } else {
            println!(
                "one wait_until condition evaluation ({what}): median {m:.2} us (runs from {lo:.2} to {hi:.2} us)"
            );
        }
    }
    session_fixed_cost(runs);
}

/// Part 4, what a session costs besides its ticks: start-up (script
/// compile, recording directory, recorder thread) and finish (report, outcome).
fn session_fixed_cost(runs: usize) {
    let fixed = median(
        (0..runs)
            .map(|_| dry_run_inline("wait(0.01);", 0.0).1)
            .collect(),
    );
    println!(
        "session start + finish (a 10 ms protocol): median {:.2} ms",
        fixed * 1e3
    );
}

fn dry_run_inline(body: &str, secs: f64) -> (f64, f64) {
    let dir = scratch();
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("bench_condition.rhai");
    let src = format!(
        "let T = {secs:.1};\nlet knee = device(\"knee\");\nknee.mode = \"position\";\n{body}\n"
    );
    std::fs::write(&path, src).expect("write");
    let mut o = SessionOptions::new(&path);
    o.out_root = Some(dir.join("sessions"));
    let w = Stopwatch::start();
    let r = run_session(&o, &SimRegistry, &SessionControls::default(), None).expect("session");
    let wall = w.elapsed_s();
    let _ = std::fs::remove_dir_all(&dir);
    (r.report.duration_s, wall)
}
