//! Virtual trials' speed (`cargo bench -p thera --bench trial`), in one run:
//!
//! 1. each device's dry-run speed in its shipped protocol (default
//!    patient), simulated seconds per wall second, the median of 21
//!    rounds, the protocols taking turns (target at least 2,000×);
//! 2. 1,000 patients of `protocols/populations/stiff_knees.toml` through a
//!    10-minute knee protocol (`benches/trial/knee_10min.rhai`) on every
//!    core: wall time (target under 60 s) and patients per second
//!    (`THERA_TRIAL_N` for another count);
//! 3. the speed-up from 1 to 2 jobs, 200 patients each, in alternated
//!    rounds (target at least 1.8×);
//! 4. peak resident memory (VmHWM) after 100 patients and after all of
//!    them: flat in N.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use thera_devices::SimRegistry;
use thera_engine::clock::Stopwatch;
use thera_engine::prepare::SessionOptions;
use thera_engine::session::{run_session, SessionControls};
use thera_engine::trial::{run_trial, Population, TrialOptions};

mod common;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The process's peak resident set, MB.
fn peak_mb() -> f64 {
    common::status_kb("self", "VmHWM").map_or(f64::NAN, |kb| kb as f64 / 1024.0)
}

/// A trial of patients 0 .. n on `jobs` threads: its wall time, s.
fn trial(population: &Population, n: u64, jobs: usize) -> f64 {
    let opts = TrialOptions {
        protocol: root().join("tui/benches/trial/knee_10min.rhai"),
        population: population.clone(),
        count: n,
        shard: None,
        jobs,
        sets: Default::default(),
        max_duration_s: 14_400.0,
        version: "bench".into(),
    };
    let watch = Stopwatch::start();
    let runs = run_trial(&opts, &SimRegistry, &AtomicBool::new(false), &|_, _| {})
        .expect("the trial runs");
    assert_eq!(runs.len() as u64, n);
    watch.elapsed_s()
}

/// Runs of each protocol for its dry-run speed: the median is quoted, with
/// the slowest and fastest, because a shared machine's other load moves
/// single runs by a third. The protocols take turns, round after round, so
/// that a burst of that load falls on every device's runs alike.
const SPEED_RUNS: usize = 21;

fn device_speeds() {
    println!(
        "dry-run speed of each device in its shipped protocol (default patient), median of {SPEED_RUNS} interleaved rounds (slowest .. fastest):"
    );
    let protocols = [
        ("knee", "knee_progressive_stretch.rhai"),
        ("knee", "knee_flexion_assist.rhai"),
        ("balance", "balance_beam_walking.rhai"),
        ("moonwalker", "moonwalker_supported_walking.rhai"),
        ("ankle", "ankle_range.rhai"),
    ];
    let mut speeds = vec![Vec::new(); protocols.len()];
    let mut simulated = vec![0.0; protocols.len()];
    for _ in 0..SPEED_RUNS {
        for (k, (_, protocol)) in protocols.iter().enumerate() {
            let opts = SessionOptions::new(root().join("protocols").join(protocol));
            let watch = Stopwatch::start();
            let r = run_session(&opts, &SimRegistry, &SessionControls::default(), None)
                .expect("the dry-run");
            let wall = watch.elapsed_s();
            simulated[k] = r.report.duration_s;
            speeds[k].push(simulated[k] / wall);
        }
    }
    for (k, (device, protocol)) in protocols.iter().enumerate() {
        let v = &mut speeds[k];
        v.sort_by(f64::total_cmp);
        println!(
            "  {device:<11} {protocol:<36} {:>7.1} s simulated: {:>6.0}x real time ({:.0} .. {:.0}; target at least 2000x)",
            simulated[k],
            v[SPEED_RUNS / 2],
            v[0],
            v[SPEED_RUNS - 1]
        );
    }
}

fn main() {
    device_speeds();
    let population = Population::load(&root().join("protocols/populations/stiff_knees.toml"))
        .expect("population");
    let n: u64 = common::env_or("THERA_TRIAL_N", 1000, "a count");
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());

    let t = trial(&population, 100, cores);
    println!(
        "100 patients, {cores} jobs: {t:.1} s; peak resident {:.1} MB",
        peak_mb()
    );
    let t = trial(&population, n, cores);
    println!(
        "{n} patients of a 10-minute knee protocol, {cores} jobs: {t:.1} s wall (target under 60 s), {:.1} patients/s, {:.0}x real time overall; peak resident {:.1} MB",
        n as f64 / t,
        n as f64 * 600.0 / t,
        peak_mb()
    );

    let mut ratios = Vec::new();
    for round in 1..=2 {
        let one = trial(&population, 200, 1);
        let two = trial(&population, 200, 2);
        println!(
            "round {round}: 200 patients, 1 job {one:.1} s, 2 jobs {two:.1} s: speed-up {:.2}x",
            one / two
        );
        ratios.push(one / two);
    }
    ratios.sort_by(f64::total_cmp);
    println!(
        "speed-up from 1 to 2 jobs: {:.2}x .. {:.2}x (target at least 1.8x)",
        ratios[0],
        ratios[ratios.len() - 1]
    );
}
