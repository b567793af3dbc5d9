//! `thera doctor`: what this host gives a real-time control loop, and what
//! to change where it gives too little. It reads the kernel's preemption
//! model, the right to SCHED_FIFO and to lock memory (limits and
//! capabilities), the CPU frequency governor, isolated CPUs and nohz_full,
//! SMT and whether the host is a virtual machine — each a finding with its
//! level and, where one exists, its fix — and runs a wake-up probe: a
//! SCHED_FIFO thread on absolute deadlines at 1 kHz, paced by the very
//! clock the control loop uses, whose lateness histogram is the floor this
//! host gives any loop. A verdict sums it up; `thera run` records the
//! verdict of the checks (without the probe) in its manifest.
//!
//! The checks read the host through [`HostView`], so that each is tested
//! against the files of hosts this one is not.

use std::time::Duration;

use serde::Serialize;

use crate::clock::{setup_realtime_thread, RealtimeClock, RealtimeReport};
use crate::latency::{duration_text, Histogram, Summary};

/// How a finding bears on a 1 kHz loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Level {
    /// As a real-time host should be.
    Ok,
    /// Worth knowing; not a fault of the host's set-up.
    Info,
    /// Costs latency or predictability; the loop runs, with outliers.
    Warn,
    /// A 1 kHz loop cannot be relied on here.
    Bad,
}

impl Level {
    /// Its word in the text output.
    pub fn word(self) -> &'static str {
        match self {
            Level::Ok => "ok",
            Level::Info => "info",
            Level::Warn => "WARN",
            Level::Bad => "BAD",
        }
    }
}

/// One check of the host.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finding {
    /// What was checked.
    pub check: &'static str,
    /// How it bears on the loop.
    pub level: Level,
    /// What was found.
    pub found: String,
    /// What to do about it (none where nothing needs doing).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fix: Option<String>,
}

/// The host as the checks read it: files of /proc and /sys, resource
/// limits, capabilities, and whether SCHED_FIFO is granted.
pub trait HostView {
    /// The contents of a file (none when it does not exist or cannot be
    /// read).
    fn file(&self, path: &str) -> Option<String>;
    /// A resource limit's soft value (none: unlimited).
    fn rlimit(&self, resource: Resource) -> Option<u64>;
    /// Whether SCHED_FIFO at the control loop's priority is granted to a
    /// thread of this process, or the OS's refusal.
    fn try_sched_fifo(&self) -> Result<(), String>;
}

/// The resource limits the checks read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resource {
    /// RLIMIT_RTPRIO: the highest real-time priority an unprivileged
    /// process may take.
    RtPrio,
    /// RLIMIT_MEMLOCK: how much memory it may lock, bytes.
    MemLock,
}

/// This host.
pub struct ThisHost;

impl HostView for ThisHost {
    fn file(&self, path: &str) -> Option<String> {
        std::fs::read_to_string(path).ok()
    }

    fn rlimit(&self, resource: Resource) -> Option<u64> {
        let r = match resource {
            Resource::RtPrio => libc::RLIMIT_RTPRIO,
            Resource::MemLock => libc::RLIMIT_MEMLOCK,
        };
        let mut lim = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit(2) writes the limit into a value on our stack.
        #[allow(unsafe_code)]
        let ok = unsafe { libc::getrlimit(r, &mut lim) } == 0;
        (ok && lim.rlim_cur != libc::RLIM_INFINITY).then_some(lim.rlim_cur)
    }

    fn try_sched_fifo(&self) -> Result<(), String> {
        // On a thread of its own, which then ends: the caller's scheduling
        // stays as it was.
        std::thread::spawn(|| {
            let param = libc::sched_param {
                sched_priority: PRIORITY,
            };
            // SAFETY: sched_setscheduler(2) on the calling thread with a
            // parameter on our stack.
            #[allow(unsafe_code)]
            let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
            if r == 0 {
                Ok(())
            } else {
                Err(std::io::Error::last_os_error().to_string())
            }
        })
        .join()
        .unwrap_or_else(|_| Err("the probe thread panicked".into()))
    }
}

/// The control loop's SCHED_FIFO priority (see
/// [`setup_realtime_thread`]).
pub const PRIORITY: i32 = 50;

/// What `thera run` locks in memory, at most: it locks every page as it is
/// touched (mlockall with MCL_ONFAULT), so what it locks is what it keeps
/// resident — the binary, the heap with the row pool, the stacks as far as
/// they are used (measured: 15 MB for the knee) — with room for four
/// devices on CANopen and their frame logs.
pub fn locked_bytes() -> u64 {
    64 * 1024 * 1024
}

/// Capability bits of /proc/self/status's CapEff line.
fn capability(host: &dyn HostView, bit: u32) -> bool {
    host.file("/proc/self/status")
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|caps| caps & (1 << bit) != 0)
}

const CAP_IPC_LOCK: u32 = 14;
const CAP_SYS_NICE: u32 = 23;

fn mib(bytes: u64) -> String {
    format!("{:.0} MiB", bytes as f64 / (1024.0 * 1024.0))
}

/// Every check of the host, in order.
pub fn inspect(host: &dyn HostView) -> Vec<Finding> {
    let mut out = vec![preemption(host)];
    out.push(sched_fifo(host));
    out.push(memlock(host));
    out.push(governor(host));
    out.push(isolation(host));
    out.push(smt(host));
    out.push(virtualised(host));
    out
}

fn preemption(host: &dyn HostView) -> Finding {
    let version = host
        .file("/proc/sys/kernel/version")
        .unwrap_or_default()
        .trim()
        .to_string();
    let rt = host
        .file("/sys/kernel/realtime")
        .is_some_and(|s| s.trim() == "1")
        || version.contains("PREEMPT_RT");
    let rt_fix = Some(
        "boot a PREEMPT_RT kernel (Debian: linux-image-rt-amd64; Ubuntu: the real-time kernel of Ubuntu Pro; Fedora/RHEL: kernel-rt)"
            .to_string(),
    );
    if rt {
        return Finding {
            check: "kernel preemption",
            level: Level::Ok,
            found: format!("PREEMPT_RT ({version})"),
            fix: None,
        };
    }
    // A dynamic kernel says its model in debugfs, or on its command line.
    let model = host
        .file("/sys/kernel/debug/sched/preempt")
        .and_then(|s| {
            s.split_whitespace()
                .find(|w| w.starts_with('('))
                .map(|w| w.trim_matches(|c| c == '(' || c == ')').to_string())
        })
        .or_else(|| {
            host.file("/proc/cmdline").and_then(|c| {
                c.split_whitespace()
                    .find_map(|w| w.strip_prefix("preempt="))
                    .map(str::to_string)
            })
        });
    let (level, found) = if version.contains("PREEMPT_DYNAMIC") {
        match model.as_deref() {
            Some("full") => (
                Level::Warn,
                "PREEMPT_DYNAMIC, model full: preemptible, not real-time".to_string(),
            ),
            Some(m) => (
                Level::Bad,
                format!("PREEMPT_DYNAMIC, model {m}: kernel code is not preempted for the loop"),
            ),
            None => (
                Level::Warn,
                "PREEMPT_DYNAMIC, model not known (no preempt= on the command line, debugfs not mounted): at best full preemption, not real-time".to_string(),
            ),
        }
    } else if version.contains("PREEMPT") {
        (
            Level::Warn,
            "PREEMPT: preemptible, not real-time".to_string(),
        )
    } else {
        (
            Level::Bad,
            "no kernel preemption (a server kernel): the loop waits for kernel code to yield"
                .to_string(),
        )
    };
    Finding {
        check: "kernel preemption",
        level,
        found: format!("{found} ({version})"),
        fix: rt_fix,
    }
}

fn sched_fifo(host: &dyn HostView) -> Finding {
    let rtprio = host.rlimit(Resource::RtPrio);
    let limit = rtprio.map_or("unlimited".to_string(), |v| v.to_string());
    let cap = capability(host, CAP_SYS_NICE);
    match host.try_sched_fifo() {
        Ok(()) => Finding {
            check: "SCHED_FIFO",
            level: Level::Ok,
            found: format!(
                "granted at priority {PRIORITY} (RLIMIT_RTPRIO {limit}{})",
                if cap { ", CAP_SYS_NICE" } else { "" }
            ),
            fix: None,
        },
        Err(e) => Finding {
            check: "SCHED_FIFO",
            level: Level::Bad,
            found: format!(
                "refused at priority {PRIORITY}: {e} (RLIMIT_RTPRIO {limit}, no CAP_SYS_NICE): the loop runs as an ordinary thread"
            ),
            fix: Some(format!(
                "let the user take real-time priority: a line `USER - rtprio {PRIORITY}` in /etc/security/limits.d/thera.conf (then log in again), or `setcap cap_sys_nice,cap_ipc_lock+ep $(command -v thera)`"
            )),
        },
    }
}

fn memlock(host: &dyn HostView) -> Finding {
    let need = locked_bytes();
    let cap = capability(host, CAP_IPC_LOCK);
    let limit = host.rlimit(Resource::MemLock);
    let enough = cap || limit.is_none_or(|l| l >= need);
    let found = format!(
        "RLIMIT_MEMLOCK {}{}; thera run locks what it touches, at most about {}",
        limit.map_or("unlimited".to_string(), mib),
        if cap {
            ", CAP_IPC_LOCK (no limit applies)"
        } else {
            ""
        },
        mib(need),
    );
    Finding {
        check: "locked memory",
        level: if enough { Level::Ok } else { Level::Bad },
        found,
        fix: (!enough).then(|| {
            format!(
                "raise the limit to at least {}: a line `USER - memlock {}` (KiB) in /etc/security/limits.d/thera.conf, or `setcap cap_ipc_lock+ep $(command -v thera)`; without it page faults can stall the loop",
                mib(need),
                need / 1024
            )
        }),
    }
}

fn cpus(host: &dyn HostView) -> usize {
    host.file("/sys/devices/system/cpu/online")
        .map(|s| {
            s.trim()
                .split(',')
                .map(|r| match r.split_once('-') {
                    Some((a, b)) => {
                        b.trim()
                            .parse::<usize>()
                            .unwrap_or(0)
                            .saturating_sub(a.trim().parse::<usize>().unwrap_or(0))
                            + 1
                    }
                    None => usize::from(!r.trim().is_empty()),
                })
                .sum()
        })
        .unwrap_or(1)
        .max(1)
}

fn governor(host: &dyn HostView) -> Finding {
    let n = cpus(host);
    let found: Vec<String> = (0..n)
        .filter_map(|c| {
            host.file(&format!(
                "/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
            ))
            .map(|g| g.trim().to_string())
        })
        .collect();
    if found.is_empty() {
        return Finding {
            check: "CPU frequency governor",
            level: Level::Info,
            found: "no cpufreq (a virtual machine, or a fixed frequency): nothing to set".into(),
            fix: None,
        };
    }
    let slow: Vec<&String> = found.iter().filter(|g| *g != "performance").collect();
    Finding {
        check: "CPU frequency governor",
        level: if slow.is_empty() { Level::Ok } else { Level::Warn },
        found: format!("{} on {} CPUs", dedup(&found).join(", "), found.len()),
        fix: (!slow.is_empty()).then(|| {
            "set the performance governor (`cpupower frequency-set -g performance`, or `performance` into each /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor): a core clocking up from idle wakes the loop late".to_string()
        }),
    }
}

fn dedup(v: &[String]) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for s in v {
        if !out.contains(s) {
            out.push(s.clone());
        }
    }
    out
}

fn isolation(host: &dyn HostView) -> Finding {
    let list = |p: &str| {
        host.file(p)
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty() && s != "(null)")
    };
    let isolated = list("/sys/devices/system/cpu/isolated");
    let nohz = list("/sys/devices/system/cpu/nohz_full");
    let last = cpus(host).saturating_sub(1);
    let level = match (&isolated, &nohz) {
        (Some(_), Some(_)) => Level::Ok,
        _ => Level::Warn,
    };
    Finding {
        check: "isolated CPUs",
        level,
        found: format!(
            "isolated: {}; nohz_full: {}; the control loop pins itself to CPU {last}",
            isolated.as_deref().unwrap_or("none"),
            nohz.as_deref().unwrap_or("none")
        ),
        fix: (level != Level::Ok).then(|| {
            format!(
                "keep other work off the loop's CPU: `isolcpus={last} nohz_full={last} rcu_nocbs={last}` on the kernel command line"
            )
        }),
    }
}

fn smt(host: &dyn HostView) -> Finding {
    match host
        .file("/sys/devices/system/cpu/smt/active")
        .map(|s| s.trim().to_string())
    {
        Some(a) if a == "1" => Finding {
            check: "SMT",
            level: Level::Warn,
            found: "on: the loop's core shares its execution units with a sibling thread".into(),
            fix: Some(
                "`nosmt` on the kernel command line, or `echo off > /sys/devices/system/cpu/smt/control`"
                    .into(),
            ),
        },
        Some(_) => Finding {
            check: "SMT",
            level: Level::Ok,
            found: "off".into(),
            fix: None,
        },
        None => Finding {
            check: "SMT",
            level: Level::Info,
            found: "not reported by the kernel".into(),
            fix: None,
        },
    }
}

fn virtualised(host: &dyn HostView) -> Finding {
    let vm = host.file("/proc/cpuinfo").is_some_and(|c| {
        c.lines()
            .any(|l| l.starts_with("flags") && l.split_whitespace().any(|f| f == "hypervisor"))
    });
    Finding {
        check: "virtual machine",
        level: if vm { Level::Warn } else { Level::Ok },
        found: if vm {
            "yes (the CPU's hypervisor flag): the host can deschedule this machine's CPUs, a floor no set-up inside removes".into()
        } else {
            "no".into()
        },
        fix: vm
            .then(|| "run sessions on bare metal, or on a VM with dedicated, pinned vCPUs".into()),
    }
}

/// The wake-up probe's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Probe {
    /// Its period, s.
    pub period_s: f64,
    /// What real-time set-up it obtained (as the control loop's).
    pub realtime: RealtimeReport,
    /// Its wake-ups' lateness.
    pub lateness: Summary,
}

/// Wake `seconds × rate_hz` times on absolute deadlines at `rate_hz`, on a
/// thread set up as the control loop's (SCHED_FIFO, locked memory, pinned
/// to the last CPU) and paced by the same clock; the lateness of each
/// wake-up. The wake-ups are counted, not the seconds: a host that stalls
/// the probe makes it last longer.
pub fn probe(seconds: f64, rate_hz: f64) -> Probe {
    let (realtime, lateness, overruns) = probe_wakeups(seconds, rate_hz);
    Probe {
        period_s: 1.0 / rate_hz,
        realtime,
        lateness: lateness.summary(overruns),
    }
}

/// [`probe`]'s wake-ups as they were counted: the set-up obtained, the
/// lateness histogram and the overruns (for a benchmark that pools rounds).
pub fn probe_wakeups(seconds: f64, rate_hz: f64) -> (RealtimeReport, Histogram, u64) {
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let n = (seconds * rate_hz).round().max(1.0) as u64;
    std::thread::spawn(move || {
        let realtime = setup_realtime_thread();
        let mut clock = RealtimeClock::new(period);
        for _ in 0..n {
            clock.wait_next();
        }
        (realtime, clock.lateness().clone(), clock.overruns())
    })
    .join()
    .unwrap_or_else(|_| (RealtimeReport::default(), Histogram::new(), 0))
}

/// The probe as a finding: p99.9 within a tenth of the period is a host a
/// 1 kHz loop can rely on; within the period, one with outliers; past it,
/// one where deadlines are missed.
pub fn probe_finding(p: &Probe) -> Finding {
    let period_us = p.period_s * 1e6;
    let l = &p.lateness;
    let level = if l.p99_9_us <= 0.1 * period_us && l.max_us <= period_us {
        Level::Ok
    } else if l.p99_9_us <= period_us {
        Level::Warn
    } else {
        Level::Bad
    };
    Finding {
        check: "wake-up probe",
        level,
        found: format!(
            "{} at {:.0} Hz ({}; {})",
            l.line(),
            1.0 / p.period_s,
            p.realtime.sched_fifo,
            p.realtime.affinity
        ),
        fix: (level != Level::Ok).then(|| {
            "the findings above are the usual causes; the probe's p99.9 is the floor any loop here sees".to_string()
        }),
    }
}

/// The verdict over `findings`: the worst level, and a line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    /// The worst level among the findings.
    pub level: Level,
    /// In words, naming what falls short.
    pub text: String,
}

/// Sum `findings` up.
pub fn verdict(findings: &[Finding]) -> Verdict {
    let level = findings.iter().map(|f| f.level).max().unwrap_or(Level::Ok);
    let short: Vec<String> = findings
        .iter()
        .filter(|f| f.level >= Level::Warn)
        .map(|f| format!("{} ({})", f.check, f.level.word()))
        .collect();
    let text = match level {
        Level::Ok | Level::Info => "a real-time host: nothing falls short".to_string(),
        Level::Warn => format!("a 1 kHz loop runs here with outliers: {}", short.join(", ")),
        Level::Bad => format!(
            "not a real-time host: a 1 kHz loop cannot be relied on: {}",
            short.join(", ")
        ),
    };
    Verdict { level, text }
}

/// The probe's lateness as a text histogram: one row per bucket with a
/// count, a bar scaled to the largest.
pub fn histogram_text(l: &Summary) -> String {
    let most = l.buckets.iter().map(|b| b.count).max().unwrap_or(0).max(1);
    let mut s = String::new();
    for b in &l.buckets {
        let bar = ((b.count as f64 / most as f64) * 40.0).ceil() as usize;
        let to = b.to_us.map_or("up".to_string(), duration_text);
        s += &format!(
            "  {:>9} .. {:<9} {:>8}  {}\n",
            duration_text(b.from_us),
            to,
            b.count,
            "#".repeat(bar)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    /// A host made of the files, limits and answers a test gives.
    struct Fake {
        files: BTreeMap<&'static str, &'static str>,
        rtprio: Option<u64>,
        memlock: Option<u64>,
        fifo: Result<(), String>,
    }

    impl HostView for Fake {
        fn file(&self, path: &str) -> Option<String> {
            self.files.get(path).map(|s| s.to_string())
        }
        fn rlimit(&self, r: Resource) -> Option<u64> {
            match r {
                Resource::RtPrio => self.rtprio,
                Resource::MemLock => self.memlock,
            }
        }
        fn try_sched_fifo(&self) -> Result<(), String> {
            self.fifo.clone()
        }
    }

    fn level_of(f: &[Finding], check: &str) -> Level {
        f.iter().find(|x| x.check == check).unwrap().level
    }

    #[test]
    fn a_tuned_preempt_rt_host_falls_short_nowhere() {
        let host = Fake {
            files: BTreeMap::from([
                ("/sys/kernel/realtime", "1\n"),
                ("/proc/sys/kernel/version", "#1 SMP PREEMPT_RT Tue Jan 6\n"),
                ("/proc/self/status", "CapEff:\t0000000000000000\n"),
                ("/sys/devices/system/cpu/online", "0-3\n"),
                (
                    "/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor",
                    "performance\n",
                ),
                (
                    "/sys/devices/system/cpu/cpu1/cpufreq/scaling_governor",
                    "performance\n",
                ),
                (
                    "/sys/devices/system/cpu/cpu2/cpufreq/scaling_governor",
                    "performance\n",
                ),
                (
                    "/sys/devices/system/cpu/cpu3/cpufreq/scaling_governor",
                    "performance\n",
                ),
                ("/sys/devices/system/cpu/isolated", "3\n"),
                ("/sys/devices/system/cpu/nohz_full", "3\n"),
                ("/sys/devices/system/cpu/smt/active", "0\n"),
                ("/proc/cpuinfo", "flags\t\t: fpu vme sse2\n"),
            ]),
            rtprio: Some(95),
            memlock: None,
            fifo: Ok(()),
        };
        let f = inspect(&host);
        assert!(f.iter().all(|x| x.level == Level::Ok), "{f:#?}");
        assert!(f.iter().all(|x| x.fix.is_none()), "{f:#?}");
        let v = verdict(&f);
        assert_eq!(v.level, Level::Ok);
        assert_eq!(v.text, "a real-time host: nothing falls short");
        assert!(f[0].found.starts_with("PREEMPT_RT"), "{}", f[0].found);
    }

    #[test]
    fn a_stock_desktop_gets_its_warnings_each_with_its_fix() {
        let host = Fake {
            files: BTreeMap::from([
                ("/proc/sys/kernel/version", "#1 SMP PREEMPT_DYNAMIC\n"),
                ("/proc/cmdline", "quiet splash preempt=full\n"),
                ("/proc/self/status", "CapEff:\t0000000000000000\n"),
                ("/sys/devices/system/cpu/online", "0-1\n"),
                (
                    "/sys/devices/system/cpu/cpu0/cpufreq/scaling_governor",
                    "powersave\n",
                ),
                (
                    "/sys/devices/system/cpu/cpu1/cpufreq/scaling_governor",
                    "powersave\n",
                ),
                ("/sys/devices/system/cpu/isolated", "\n"),
                ("/sys/devices/system/cpu/smt/active", "1\n"),
                ("/proc/cpuinfo", "flags\t\t: fpu vme\n"),
            ]),
            rtprio: Some(95),
            memlock: None,
            fifo: Ok(()),
        };
        let f = inspect(&host);
        for check in [
            "kernel preemption",
            "CPU frequency governor",
            "isolated CPUs",
            "SMT",
        ] {
            assert_eq!(level_of(&f, check), Level::Warn, "{check}: {f:#?}");
            let fix = f.iter().find(|x| x.check == check).unwrap().fix.clone();
            assert!(fix.is_some(), "{check}");
        }
        assert!(f[0].found.contains("model full"), "{}", f[0].found);
        let iso = f.iter().find(|x| x.check == "isolated CPUs").unwrap();
        assert!(
            iso.fix
                .as_deref()
                .unwrap()
                .contains("isolcpus=1 nohz_full=1"),
            "{iso:?}"
        );
        let v = verdict(&f);
        assert_eq!(v.level, Level::Warn);
        assert!(v.text.contains("kernel preemption (WARN)"), "{}", v.text);
    }

    #[test]
    fn an_unprivileged_user_on_a_server_kernel_is_told_what_to_change() {
        let host = Fake {
            files: BTreeMap::from([
                ("/proc/sys/kernel/version", "#1 SMP\n"),
                ("/proc/self/status", "CapEff:\t0000000000000000\n"),
                ("/proc/cpuinfo", "flags\t\t: fpu hypervisor\n"),
            ]),
            rtprio: Some(0),
            memlock: Some(8 * 1024 * 1024),
            fifo: Err("Operation not permitted (os error 1)".into()),
        };
        let f = inspect(&host);
        assert_eq!(level_of(&f, "kernel preemption"), Level::Bad);
        assert_eq!(level_of(&f, "SCHED_FIFO"), Level::Bad);
        assert_eq!(level_of(&f, "locked memory"), Level::Bad);
        assert_eq!(level_of(&f, "virtual machine"), Level::Warn);
        let fifo = f.iter().find(|x| x.check == "SCHED_FIFO").unwrap();
        assert!(fifo.found.contains("RLIMIT_RTPRIO 0"), "{fifo:?}");
        assert!(
            fifo.fix.as_deref().unwrap().contains("rtprio 50"),
            "{fifo:?}"
        );
        let mem = f.iter().find(|x| x.check == "locked memory").unwrap();
        assert!(mem.found.starts_with("RLIMIT_MEMLOCK 8 MiB"), "{mem:?}");
        assert!(mem.fix.as_deref().unwrap().contains("memlock"), "{mem:?}");
        assert_eq!(verdict(&f).level, Level::Bad);
        // Root's capabilities lift the limits.
        let root = Fake {
            files: BTreeMap::from([("/proc/self/status", "CapEff:\t000001ffffffffff\n")]),
            rtprio: Some(0),
            memlock: Some(8 * 1024 * 1024),
            fifo: Ok(()),
        };
        let f = inspect(&root);
        assert_eq!(level_of(&f, "locked memory"), Level::Ok);
        assert!(f[2].found.contains("CAP_IPC_LOCK"), "{}", f[2].found);
    }

    #[test]
    fn the_probe_is_judged_by_its_p99_9_against_the_period() {
        let mut h = crate::latency::Histogram::new();
        for _ in 0..999 {
            h.record_ns(30_000);
        }
        h.record_ns(400_000);
        let p = Probe {
            period_s: 0.001,
            realtime: RealtimeReport::default(),
            lateness: h.summary(0),
        };
        assert_eq!(probe_finding(&p).level, Level::Ok);
        h.record_ns(2_000_000);
        h.record_ns(2_000_000);
        let p = Probe {
            lateness: h.summary(2),
            ..p
        };
        assert_eq!(probe_finding(&p).level, Level::Bad, "{:?}", p.lateness);
        let text = histogram_text(&p.lateness);
        assert_eq!(text.lines().count(), p.lateness.buckets.len());
        assert!(text.contains("2.0 ms .. 2.5 ms"), "{text}");
    }
}
