//! The control loop's wake-up lateness against the host's floor (`cargo
//! bench -p thera --bench lateness`): `thera doctor`'s probe (a SCHED_FIFO
//! thread waking on absolute deadlines at 1 kHz, with the control loop's
//! clock, scheduling and core) and the knee's real-time control loop doing
//! its work, 10 s each, alternated over rounds on the same machine in the
//! same minutes (6 rounds; `THERA_LATENESS_ROUNDS` for another count).
//! Each round gives both histograms' quantiles and the ratio of the loop's
//! p99.9 to the probe's; then the rounds pooled, each side's wake-ups in
//! one histogram, and the ratio of the pooled p99.9 — the cost of the
//! loop's own work and set-up over what the host gives any loop (target: at
//! most 1.2). A single round's tail is a handful of wake-ups and on a
//! shared host swings with its stalls; the pooled one is the measure.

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

fn main() {
    let rounds: usize = common::env_or("THERA_LATENESS_ROUNDS", 6, "a count");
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
        "pooled session p99.9 / probe p99.9 = {:.2} (target at most 1.2); the rounds' ratios {:.2} .. {:.2}, median {:.2}",
        ratio(&p, &s),
        ratios[0],
        ratios[ratios.len() - 1],
        ratios[ratios.len() / 2]
    );
}
