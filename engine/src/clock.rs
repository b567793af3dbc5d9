//! Clocks (contract 3). Session time is always `tick × period`; what differs
//! is how a tick is paced. The virtual clock runs ticks as fast as the host
//! allows (dry-runs); the real-time clock paces them against absolute
//! deadlines, sleeping to just before each deadline and spinning the rest,
//! and counts overruns. This module is the only place that reads the wall
//! clock (enforced by clippy `disallowed-methods` everywhere else).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::latency::Histogram;

/// A duration in ns, saturated.
fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// Which clock paces a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockKind {
    /// Virtual time: the script runs in zero session time between blocking
    /// calls; a blocking call steps every device tick by tick.
    Virtual,
    /// Real time: a control thread ticks on absolute deadlines.
    Realtime,
}

/// How a wait for the next deadline ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// At the deadline, or past it.
    Deadline,
    /// Ahead of it, because the request flag was raised (a stop): the tick
    /// that follows takes the deadline's place, so that a stop's first
    /// command goes out now rather than up to a period later.
    Request,
}

/// The real-time pacer: absolute deadlines, sleep then spin, overruns
/// counted, and the lateness of every wake-up in a histogram.
#[derive(Debug)]
pub struct RealtimeClock {
    start: Instant,
    period: Duration,
    spin: Duration,
    next: Duration,
    overruns: u64,
    lateness: Histogram,
    last_ns: u64,
    answered: bool,
}

impl RealtimeClock {
    /// A pacer with the given period; the first deadline is one period from now.
    #[allow(clippy::disallowed_methods)] // the clock module owns the wall clock
    pub fn new(period: Duration) -> RealtimeClock {
        RealtimeClock {
            start: Instant::now(),
            period,
            spin: Duration::from_micros(80),
            next: period,
            overruns: 0,
            lateness: Histogram::new(),
            last_ns: 0,
            answered: false,
        }
    }

    /// Wait for the next deadline. A deadline already passed when called is an
    /// overrun; if the loop fell more than one period behind it resynchronises
    /// instead of bursting ticks. Every wake-up's lateness — the time past
    /// the deadline when the wait returns (a sleep that overslept, or an
    /// overrun) — is counted.
    pub fn wait_next(&mut self) {
        self.wait(None);
    }

    /// [`wait_next`](Self::wait_next), cut short once `request` is raised:
    /// the flag is looked at before each sleep and each spin, and a thread
    /// that raises it and then unparks this one (as
    /// [`SessionControls::request_stop`](crate::session::SessionControls::request_stop)
    /// does) ends the sleep at once. One request is answered once: after a
    /// [`Wake::Request`] this clock waits out its deadlines whatever the
    /// flag says, so a flag left raised never turns the loop into a burst
    /// of ticks. An early wake-up is counted in the lateness histogram as
    /// every wake-up is, with no lateness (it came ahead of its deadline).
    pub fn wait_next_or(&mut self, request: &AtomicBool) -> Wake {
        if self.answered {
            self.wait(None)
        } else {
            self.wait(Some(request))
        }
    }

    #[allow(clippy::disallowed_methods)] // the clock module owns the wall clock
    fn wait(&mut self, request: Option<&AtomicBool>) -> Wake {
        let deadline = self.start + self.next;
        let mut now = Instant::now();
        if now > deadline {
            self.overruns += 1;
            let late = now - deadline;
            self.last_ns = nanos(late);
            self.lateness.record_ns(self.last_ns);
            if late > self.period {
                self.next = (now - self.start) + self.period;
                return Wake::Deadline;
            }
            self.next += self.period;
            return Wake::Deadline;
        }
        loop {
            if request.is_some_and(|r| r.load(Ordering::SeqCst)) {
                // Counted as every wake-up is, and not late: ahead of time.
                self.answered = true;
                self.last_ns = 0;
                self.lateness.record_ns(0);
                self.next += self.period;
                return Wake::Request;
            }
            if now >= deadline {
                break;
            }
            let remaining = deadline - now;
            if remaining > self.spin {
                // Parked rather than slept, so that an unpark ends the
                // sleep (the same kernel timer either way); a spurious
                // return only comes round the loop again.
                std::thread::park_timeout(remaining - self.spin);
            } else {
                std::hint::spin_loop();
            }
            now = Instant::now();
        }
        self.last_ns = nanos(now - deadline);
        self.lateness.record_ns(self.last_ns);
        self.next += self.period;
        Wake::Deadline
    }

    /// How late the last wake-up came, ns.
    pub fn last_lateness_ns(&self) -> u64 {
        self.last_ns
    }

    /// The lateness of every wake-up so far.
    pub fn lateness(&self) -> &Histogram {
        &self.lateness
    }

    /// Deadlines missed so far.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Worst lateness past a deadline, s (an overrun's, or a sleep's that
    /// woke past it).
    pub fn worst_lateness_s(&self) -> f64 {
        self.lateness.max_ns() as f64 * 1e-9
    }
}

/// A stopwatch for the command line's status line and for benchmarks.
/// Never used to decide anything inside a session.
#[derive(Debug, Clone, Copy)]
pub struct Stopwatch(Instant);

impl Stopwatch {
    /// Start now.
    #[allow(clippy::disallowed_methods)] // the clock module owns the wall clock
    pub fn start() -> Stopwatch {
        Stopwatch(Instant::now())
    }
    /// Seconds since start.
    pub fn elapsed_s(&self) -> f64 {
        self.0.elapsed().as_secs_f64()
    }
}

/// An RFC 3339 UTC time from [`wall_clock_utc`] as a directory name's
/// stamp: `2026-12-17T15:20:00Z` → `20261217T152000`.
pub fn dir_stamp(utc: &str) -> String {
    utc.chars()
        .filter(|c| c.is_ascii_digit() || *c == 'T')
        .collect()
}

/// The current wall-clock time as an RFC 3339 UTC string, for the manifest
/// and session directory names only (never for telemetry or events).
#[allow(clippy::disallowed_methods)] // the clock module owns the wall clock
pub fn wall_clock_utc() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    format_utc(secs)
}

/// Format seconds since the Unix epoch as `YYYY-MM-DDTHH:MM:SSZ` (RFC 3339,
/// UTC, whole seconds).
pub fn format_utc(secs: u64) -> String {
    i64::try_from(secs)
        .ok()
        .and_then(|s| time::OffsetDateTime::from_unix_timestamp(s).ok())
        .and_then(|t| {
            t.format(&time::format_description::well_known::Rfc3339)
                .ok()
        })
        .unwrap_or_else(|| "9999-12-31T23:59:59Z".into())
}

/// Seconds since the Unix epoch of an RFC 3339 time (`2026-12-17T15:20:00Z`,
/// or with an offset); None when `utc` is not one.
pub fn parse_utc(utc: &str) -> Option<i64> {
    time::OffsetDateTime::parse(utc, &time::format_description::well_known::Rfc3339)
        .ok()
        .map(|t| t.unix_timestamp())
}

/// What the real-time setup of the control thread obtained from the OS.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RealtimeReport {
    /// SCHED_FIFO priority obtained, or why not.
    pub sched_fifo: String,
    /// mlockall result.
    pub mlockall: String,
    /// Core the control thread was pinned to, or why not.
    pub affinity: String,
}

/// Stack the calling thread touches once at set-up, so that the pages a
/// loop's calls reach are there (and, locked on fault, stay) before the
/// first deadline.
pub const PREFAULT_STACK_BYTES: usize = 256 * 1024;

/// Touch [`PREFAULT_STACK_BYTES`] of the calling thread's stack.
#[inline(never)]
fn prefault_stack() {
    let mut buf = [0u8; PREFAULT_STACK_BYTES];
    // Written through black_box: the compiler may not drop the touch.
    std::hint::black_box(&mut buf);
    for b in buf.iter_mut().step_by(4096) {
        *b = 1;
    }
    std::hint::black_box(&buf);
}

/// Ask the OS for real-time scheduling of the calling thread: SCHED_FIFO,
/// locked memory, pinned to the last core. Each failure is reported, not fatal.
pub fn setup_realtime_thread() -> RealtimeReport {
    let ncpu = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    setup_realtime_thread_on(ncpu.saturating_sub(1), 50)
}

/// The same at SCHED_FIFO `priority`, pinned to `core` (`thera drive-sim`
/// takes the first core and a priority below the control loop's, so that
/// a simulated drive answers as a drive's own processor would).
pub fn setup_realtime_thread_on(core: usize, priority: i32) -> RealtimeReport {
    let mut r = RealtimeReport::default();
    // SAFETY-justified FFI: these three libc calls take plain values or a
    // pointer to a stack value that outlives the call; no memory is shared.
    #[allow(unsafe_code)]
    unsafe {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        r.sched_fifo = if libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 {
            format!("SCHED_FIFO priority {priority}")
        } else {
            format!("refused: {}", std::io::Error::last_os_error())
        };
        // Lock what is touched, as it is touched (MCL_ONFAULT, Linux 4.4):
        // every page the loops use stays in memory, and the reserve of a
        // stack no one reaches (the script thread's, sized for its call
        // depth) takes none. A kernel without it locks everything.
        r.mlockall =
            if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) == 0 {
                "locked as touched (MCL_ONFAULT)".into()
            } else if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) == 0 {
                "locked".into()
            } else {
                format!("refused: {}", std::io::Error::last_os_error())
            };
        prefault_stack();
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(core, &mut set);
        r.affinity =
            if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
                format!("core {core}")
            } else {
                format!("refused: {}", std::io::Error::last_os_error())
            };
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_formatting_matches_known_dates() {
        assert_eq!(format_utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(format_utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(format_utc(1_796_000_000), "2026-11-30T00:53:20Z");
        for secs in [0, 951_782_400, 1_796_000_000] {
            assert_eq!(parse_utc(&format_utc(secs)), Some(secs as i64));
        }
        assert_eq!(parse_utc("2026-12-17T16:20:00+01:00"), Some(1_797_520_800));
        assert_eq!(parse_utc("yesterday"), None);
        assert_eq!(dir_stamp("2026-11-30T00:53:20Z"), "20261130T005320");
    }

    #[test]
    fn a_raised_request_cuts_one_wait_short_and_only_one() {
        // (That a request's unpark ends a sleep: the session's test of
        // `SessionControls::request_stop`.)
        let flag = AtomicBool::new(true);
        let mut clock = RealtimeClock::new(Duration::from_millis(5));
        assert_eq!(clock.wait_next_or(&flag), Wake::Request);
        // Counted, not late.
        assert_eq!(clock.lateness().samples(), 1);
        assert_eq!(clock.lateness().max_ns(), 0, "an early wake-up is not late");
        // The flag stays raised; the next waits are paced all the same.
        assert_eq!(clock.wait_next_or(&flag), Wake::Deadline);
        assert_eq!(clock.wait_next_or(&flag), Wake::Deadline);
        assert_eq!(clock.lateness().samples(), 3);
    }
}
