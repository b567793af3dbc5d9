//! The control loop's wake-up lateness against the host's floor (`cargo
//! bench -p thera --bench lateness`), two ways, in one run:
//!
//! 1. **Interleaved** (the measure): one SCHED_FIFO thread on the control
//!    loop's clock, scheduling and core wakes at 1 kHz for 60 s
//!    (`THERA_LATENESS_SECONDS`), in 100 ms slices that alternate between
//!    waking alone — what `thera doctor`'s probe does — and running the
//!    knee's control loop between wake-ups. Each wake-up's lateness goes to
//!    the histogram of its slice's side. The two sides share the same
//!    seconds, so a stall of this shared host falls on both alike, and the
//!    ratio of their p99.9 is the cost of the loop's own work over what the
//!    host gives any loop (target: at most 1.2).
//! 2. **The doctor's probe against a session**: `doctor::probe_wakeups` and
//!    the knee's loop on a thread of its own, 10 s each, alternated over 2
//!    rounds (`THERA_LATENESS_ROUNDS`), each round's ratio and the rounds
//!    pooled. Seconds apart, a single round's tail swings with the host's
//!    stalls; it is shown beside the first for that reason.

use std::time::Duration;

use thera_engine::clock::{setup_realtime_thread, RealtimeClock};
use thera_engine::doctor;
use thera_engine::latency::{Histogram, Summary};

mod common;

const SECONDS: f64 = 10.0;

/// The knee's loop for `SECONDS` at 1 kHz on the real-time clock: its
/// wake-ups' lateness and its overruns.
fn session() -> (Histogram, u64) {
    let mut c = common::knee_loop();
    std::thread::spawn(move || {
        let _rt = setup_realtime_thread();
        let mut clock = RealtimeClock::new(Duration::from_millis(1));
        for _ in 0..(SECONDS * 1000.0) as u64 {
            c.tick();
            clock.wait_next();
            c.note_wake_lateness(clock.last_lateness_ns());
        }
        (clock.lateness().clone(), clock.overruns())
    })
    .join()
    .expect("the control thread")
}

fn line(what: &str, s: &Summary) {
    println!("  {what:<8} {}", s.line());
}

/// The loop's p99.9 over the probe's (NaN for a probe with none).
fn ratio(probe: &Summary, session: &Summary) -> f64 {
    if probe.p99_9_us > 0.0 {
        session.p99_9_us / probe.p99_9_us
    } else {
        f64::NAN
    }
}

/// The interleaved measure (see the module docs): the probe's side and the
/// loop's, each wake-up's lateness and each side's overruns.
fn interleaved(seconds: f64) -> ((Histogram, u64), (Histogram, u64)) {
    const SLICE: u64 = 100;
    let mut c = common::knee_loop();
    std::thread::spawn(move || {
        let _rt = setup_realtime_thread();
        let mut clock = RealtimeClock::new(Duration::from_millis(1));
        let (mut probe, mut session) = ((Histogram::new(), 0), (Histogram::new(), 0));
        let slices = ((seconds * 1000.0) as u64 / SLICE).max(2);
        for slice in 0..slices {
            let working = slice % 2 == 1;
            for _ in 0..SLICE {
                if working {
                    c.tick();
                }
                let before = clock.overruns();
                clock.wait_next();
                let side = if working { &mut session } else { &mut probe };
                side.0.record_ns(clock.last_lateness_ns());
                side.1 += clock.overruns() - before;
                if working {
                    c.note_wake_lateness(clock.last_lateness_ns());
                }
            }
        }
        (probe, session)
    })
    .join()
    .expect("the control thread")
}

fn main() {
    let seconds: f64 = common::env_or("THERA_LATENESS_SECONDS", 60.0, "seconds");
    println!("interleaved, {seconds} s in 100 ms slices on one real-time thread:");
    let ((alone, ao), (working, wo)) = interleaved(seconds);
    let (p, s) = (alone.summary(ao), working.summary(wo));
    line("probe", &p);
    line("loop", &s);
    println!(
        "loop p99.9 / probe p99.9 = {:.2} (target at most 1.2)",
        ratio(&p, &s)
    );

    let rounds: usize = common::env_or("THERA_LATENESS_ROUNDS", 2, "a count");
    println!("the doctor's probe and a session's loop, {SECONDS} s each, alternated:");
    let (mut all_probe, mut all_session) = (Histogram::new(), Histogram::new());
    let (mut probe_overruns, mut session_overruns) = (0, 0);
    let mut ratios = Vec::new();
    for round in 1..=rounds {
        let (_, probe, po) = doctor::probe_wakeups(SECONDS, 1000.0);
        let (session, so) = session();
        let (p, s) = (probe.summary(po), session.summary(so));
        println!("round {round}:");
        line("probe", &p);
        line("session", &s);
        let r = ratio(&p, &s);
        println!("  session p99.9 / probe p99.9 = {r:.2}");
        ratios.push(r);
        all_probe.merge(&probe);
        all_session.merge(&session);
        probe_overruns += po;
        session_overruns += so;
    }
    ratios.sort_by(|a, b| a.total_cmp(b));
    let (p, s) = (
        all_probe.summary(probe_overruns),
        all_session.summary(session_overruns),
    );
    println!("all {rounds} rounds pooled:");
    line("probe", &p);
    line("session", &s);
    println!(
        "pooled session p99.9 / probe p99.9 = {:.2}; the rounds' ratios {:.2} .. {:.2}, median {:.2}",
        ratio(&p, &s),
        ratios[0],
        ratios[ratios.len() - 1],
        ratios[ratios.len() / 2]
    );
}
