//! Resident memory of a real-time session over time (`cargo bench -p thera
//! --bench rss`): `thera run --headless` of `benches/rss/four_devices.rhai`
//! — all four device kinds in one session, with the real-time scheduling a
//! clinic's host gives it (SCHED_FIFO, mlockall, pinning, where allowed) —
//! for 60 minutes of session (`THERA_RSS_MINUTES` for another length), its
//! resident set read from `/proc/PID/status` once a minute
//! (`THERA_RSS_EVERY_S` for another interval). Prints each sample, the
//! peak (VmHWM), and the growth from the first full minute to the end;
//! targets: at most 50 MB resident, flat over time.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use thera_engine::clock::Stopwatch;

mod common;
use common::{env_or, status_kb};

/// The session's scheduling and wake-up lateness, as its manifest records them.
fn print_manifest(out: &Path) {
    let Some(path) = std::fs::read_dir(out)
        .ok()
        .and_then(|mut d| d.next())
        .and_then(|e| e.ok())
        .map(|e| e.path().join("manifest.json"))
    else {
        println!("no recording under {}", out.display());
        return;
    };
    let text = std::fs::read_to_string(&path).expect("the manifest");
    let m: serde_json::Value = serde_json::from_str(&text).expect("the manifest's JSON");
    println!("clock {}; scheduling {}", m["clock"], m["realtime"]);
    let l = &m["stats"]["wakeup_lateness"];
    println!(
        "wake-ups {}, overruns {}, p50 {} us, p99.9 {} us, max {} us; outcome {}",
        l["wakeups"], l["overruns"], l["p50_us"], l["p99_9_us"], l["max_us"], m["outcome"]["code"]
    );
}

fn mb(kb: u64) -> f64 {
    kb as f64 / 1024.0
}

fn main() {
    let minutes = env_or("THERA_RSS_MINUTES", 60.0, "a number of minutes");
    let every_s = env_or("THERA_RSS_EVERY_S", 60.0, "a number of seconds");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let protocol = root.join("benches/rss/four_devices.rhai");
    let out = std::env::temp_dir().join(format!("thera-rss-{}", std::process::id()));
    let mut child = Command::new(env!("CARGO_BIN_EXE_thera"))
        .arg("run")
        .arg(&protocol)
        .arg("--headless")
        .arg("--set")
        .arg(format!("minutes={minutes}"))
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("cannot start thera run");
    let pid = child.id().to_string();
    let watch = Stopwatch::start();
    println!("resident memory of `thera run` (four devices, {minutes} min of session), every {every_s} s:");
    let mut samples: Vec<(f64, u64)> = Vec::new();
    let mut next = every_s;
    let mut peak = 0u64;
    let status = loop {
        if let Some(status) = child.try_wait().expect("cannot wait for thera run") {
            break status;
        }
        let t = watch.elapsed_s();
        if t >= next {
            if let Some(kb) = status_kb(&pid, "VmRSS") {
                println!("  {:>7.1} min  {:>6.1} MB", t / 60.0, mb(kb));
                samples.push((t, kb));
            }
            next += every_s;
        }
        // The peak so far, read while the process still lives.
        if let Some(hwm) = status_kb(&pid, "VmHWM") {
            peak = peak.max(hwm);
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    println!("thera run ended: {status}");
    print_manifest(&out);
    let _ = std::fs::remove_dir_all(&out);
    let Some(&(_, first)) = samples.first() else {
        println!("no sample: the session ended within the first interval");
        return;
    };
    let last = samples.last().map(|s| s.1).unwrap_or(first);
    let max = samples.iter().map(|s| s.1).max().unwrap_or(first);
    println!(
        "samples {}; peak resident (VmHWM) {:.1} MB; largest sample {:.1} MB (target at most 50 MB); first {:.1} MB, last {:.1} MB: growth {:+.2} MB over {:.0} min (target flat)",
        samples.len(),
        mb(peak),
        mb(max),
        mb(first),
        mb(last),
        mb(last) - mb(first),
        (samples[samples.len() - 1].0 - samples[0].0) / 60.0
    );
}
