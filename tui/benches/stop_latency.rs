//! Stop latency (`cargo bench -p thera --bench stop_latency`): from the
//! stop request — what the monitor's stop key and a caught signal both do:
//! [`SessionControls::request_stop`], which raises the session's stop flag
//! and wakes the control thread from its wait — to the end of the control tick whose
//! command to the actuator is the protective stop's first, over 1,000
//! stops of the knee's real-time loop (SCHED_FIFO, pinned, 1 kHz, on the
//! real-time clock), each requested at a different point of its period
//! from another thread. Reported as a histogram with its quantiles; the
//! target is at most one control period.

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use thera_engine::clock::{setup_realtime_thread, RealtimeClock, Stopwatch};
use thera_engine::latency::Histogram;
use thera_engine::session::{SessionControls, EXTERNAL_OPERATOR};
use thera_engine::supervisor::StopCause;

mod common;
use common::knee_loop;

const STOPS: usize = 1000;

fn main() {
    let mut hist = Histogram::new();
    let mut rt = String::new();
    for k in 0..STOPS {
        let mut c = knee_loop();
        let controls = SessionControls::default();
        let requested = Arc::new(Mutex::new(None::<f64>));
        let watch = Stopwatch::start();
        let (ctl, at) = (controls.clone(), requested.clone());
        let control = std::thread::spawn(move || {
            let r = setup_realtime_thread();
            let mut clock = RealtimeClock::new(Duration::from_millis(1));
            ctl.wake_on_stop(std::thread::current());
            loop {
                // As the real-time backend: a raised flag latches the stop
                // at the start of the tick, whose command is then the
                // stop's; the request cuts the wait before it short.
                if ctl.stop.load(Ordering::SeqCst) && c.stop_cause().is_none() {
                    c.latch_all(StopCause::Operator);
                    c.tick();
                    return (watch.elapsed_s(), r);
                }
                c.tick();
                clock.wait_next_or(&ctl.stop);
            }
        });
        // Some ticks in, at a point of the period that moves from stop to
        // stop (k · 37 µs, modulo the period).
        std::thread::sleep(Duration::from_micros(30_000 + (k as u64 * 37) % 1000));
        *at.lock().expect("request time") = Some(watch.elapsed_s());
        controls.request_stop(EXTERNAL_OPERATOR);
        let (done, r) = control.join().expect("the control thread");
        let asked = requested.lock().expect("request time").expect("requested");
        hist.record_ns(((done - asked) * 1e9).max(0.0) as u64);
        rt = format!("{}; {}; {}", r.sched_fifo, r.mlockall, r.affinity);
    }
    let s = hist.summary(0);
    println!(
        "stop latency over {STOPS} stops of the knee's 1 kHz loop ({rt}): p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, max {:.0} us; {} of {STOPS} within one period (1 ms)",
        s.p50_us,
        s.p99_us,
        s.p99_9_us,
        s.max_us,
        within(&hist, 1_000_000)
    );
    print!("{}", thera_engine::doctor::histogram_text(&s));
}

/// Stops whose latency was at most `ns` (by bucket: those in buckets whose
/// upper edge is at most `ns`).
fn within(h: &Histogram, ns: u64) -> u64 {
    (0..thera_engine::latency::BUCKETS)
        .filter(|i| thera_engine::latency::upper_edge_ns(*i).is_some_and(|u| u <= ns))
        .map(|i| h.count(i))
        .sum()
}
