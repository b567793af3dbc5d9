//! The control loop's wake-up lateness against the host's floor (`cargo
//! bench -p thera --bench lateness`): `thera doctor`'s probe (a SCHED_FIFO
//! thread waking on absolute deadlines at 1 kHz, with the control loop's
//! clock, scheduling and core) and the knee's real-time control loop doing
//! its work, 10 s each, alternated twice on the same machine in the same
//! minutes. Each gives its histogram's quantiles; the ratio of the loop's
//! p99.9 to the probe's is the cost of the loop's own work and set-up over
//! what the host gives any loop (target: at most 1.2).

use std::time::Duration;

use thera_engine::clock::{setup_realtime_thread, RealtimeClock};
use thera_engine::doctor;
use thera_engine::latency::Summary;

mod common;

const SECONDS: f64 = 10.0;

/// The knee's loop for `SECONDS` at 1 kHz on the real-time clock.
fn session() -> Summary {
    let mut c = common::knee_loop();
    std::thread::spawn(move || {
        let _rt = setup_realtime_thread();
        let mut clock = RealtimeClock::new(Duration::from_millis(1));
        for _ in 0..(SECONDS * 1000.0) as u64 {
            c.tick();
            clock.wait_next();
            c.note_wake_lateness(clock.last_lateness_ns());
        }
        clock.lateness().summary(clock.overruns())
    })
    .join()
    .expect("the control thread")
}

fn line(what: &str, s: &Summary) {
    println!("  {what:<8} {}", s.line());
}

fn main() {
    let mut ratios = Vec::new();
    for round in 1..=2 {
        let probe = doctor::probe(SECONDS, 1000.0).lateness;
        let loop_ = session();
        println!("round {round}:");
        line("probe", &probe);
        line("session", &loop_);
        let ratio = if probe.p99_9_us > 0.0 {
            loop_.p99_9_us / probe.p99_9_us
        } else {
            f64::NAN
        };
        println!("  session p99.9 / probe p99.9 = {ratio:.2} (target at most 1.2)");
        ratios.push(ratio);
    }
    ratios.sort_by(|a, b| a.total_cmp(b));
    println!(
        "ratio of p99.9, over {} rounds: {:.2} .. {:.2}",
        ratios.len(),
        ratios[0],
        ratios[ratios.len() - 1]
    );
}
