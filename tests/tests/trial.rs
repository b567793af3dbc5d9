//! `thera trial` end to end: the per-patient CSV the same whatever the
//! threads, a population whose stiffest knees must stop giving that split
//! with stiffness named first, a worst patient reproduced by its printed
//! command, bad populations refused before anything runs, and the progress
//! bar on a terminal (in tmux).

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use thera_tests::tmux::Tmux;
use thera_tests::*;

thera_tests::binary_helpers!();

const STRETCH: &str = "protocols/knee_progressive_stretch.rhai";
const SPLIT: &str = "tests/fixtures/populations/stiffness_split.toml";

/// `thera trial ARGS --out OUT`: the output and the one trial directory.
fn trial(name: &str, args: &[&str]) -> (std::process::Output, PathBuf) {
    let out = scratch(name);
    let mut a = vec!["trial"];
    a.extend_from_slice(args);
    let o = out.display().to_string();
    a.extend(["--out", o.as_str()]);
    let output = run(&a);
    assert!(
        output.status.success(),
        "thera {}: {}",
        a.join(" "),
        String::from_utf8_lossy(&output.stderr)
    );
    (output, only_session(&out))
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The CSV as rows of cells (no field of these files is quoted).
fn csv(dir: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = read(&dir.join("patients.csv"));
    let mut lines = text.lines();
    let head = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (head, rows)
}

fn col(head: &[String], name: &str) -> usize {
    head.iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name} in {head:?}"))
}

#[test]
fn the_patients_csv_is_the_same_whatever_the_threads_and_in_shards_merged() {
    let args = [STRETCH, "--population", SPLIT, "-n", "12"];
    fn with<'a>(args: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
        [args, extra].concat()
    }
    let (output, one) = trial("trial-j1", &with(&args, &["--jobs", "1"]));
    // Not a terminal: no progress bar in what a script or a log captures.
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!stderr.contains("patients/s"), "{stderr}");
    let (_, two) = trial("trial-j2", &with(&args, &["--jobs", "2"]));
    let csv_of = |d: &Path| read(&d.join("patients.csv"));
    let whole = csv_of(&one);
    assert_eq!(
        whole,
        csv_of(&two),
        "patients.csv differs between --jobs 1 and --jobs 2"
    );
    assert_eq!(
        whole.lines().count(),
        13,
        "a header and one row per patient"
    );
    // The reports agree in everything but where the worst are written.
    let strip = |d: &Path| read(&d.join("report.txt")).replace(&d.display().to_string(), "DIR");
    assert_eq!(strip(&one), strip(&two));

    // Three shards, merged.
    let shards: Vec<PathBuf> = (0..3)
        .map(|k| {
            let shard = format!("{k}/3");
            trial(
                &format!("trial-shard{k}"),
                &with(&args, &["--shard", &shard]),
            )
            .1
        })
        .collect();
    let sizes: Vec<usize> = shards
        .iter()
        .map(|d| csv_of(d).lines().count() - 1)
        .collect();
    assert_eq!(sizes, [4, 4, 4], "each shard runs its slice");
    for (k, d) in shards.iter().enumerate() {
        let name = d.file_name().unwrap().to_string_lossy().into_owned();
        assert!(name.ends_with(&format!("-shard{k}of3")), "{name}");
    }
    let out = scratch("trial-merged");
    let mut a = vec!["trial".to_string(), "merge".into()];
    a.extend(shards.iter().map(|d| d.display().to_string()));
    a.extend(["--out".into(), out.display().to_string()]);
    let o = thera().args(&a).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let merged = only_session(&out);
    assert_eq!(csv_of(&merged), whole, "the merged CSV is the whole run's");
    assert_eq!(strip(&merged), strip(&one), "and so is the merged report");

    // A shard given twice is refused, naming the patient.
    let twice = run(&[
        "trial",
        "merge",
        shards[0].to_str().unwrap(),
        shards[0].to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(twice.status.code(), Some(1));
    let err = String::from_utf8_lossy(&twice.stderr);
    assert!(err.contains("patient 0 is in"), "{err}");
}

#[test]
fn the_stiffest_knees_stop_and_stiffness_is_named_first() {
    let (out, dir) = trial(
        "trial-split",
        &[
            STRETCH,
            "--population",
            SPLIT,
            "--json",
            "--keep",
            "stopped",
        ],
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["runs"], 40);
    assert_eq!(report["partial"], false);
    let causes: Vec<&str> = report["outcomes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["cause"].as_str().unwrap())
        .collect();
    assert!(causes.contains(&"completed"), "{causes:?}");
    assert!(
        causes.contains(&"supervisor stop SAFE-004 (load_breach)"),
        "{causes:?}"
    );
    // The split is by stiffness: every stopped knee is stiffer than every
    // knee that completed.
    let (head, rows) = csv(&dir);
    let (k, o) = (col(&head, "knee.body.end_moment_nm"), col(&head, "outcome"));
    let stiffness = |stopped: bool| -> Vec<f64> {
        rows.iter()
            .filter(|r| (r[o] != "completed") == stopped)
            .map(|r| r[k].parse().unwrap())
            .collect()
    };
    let (stopped, completed) = (stiffness(true), stiffness(false));
    assert!(!stopped.is_empty() && !completed.is_empty());
    let least_stopped = stopped.iter().copied().fold(f64::INFINITY, f64::min);
    let most_completed = completed.iter().copied().fold(0.0, f64::max);
    assert!(
        least_stopped > most_completed,
        "stopped from {least_stopped} Nm, completed up to {most_completed} Nm"
    );
    let first = &report["sensitivity"][0];
    assert_eq!(
        first["key"], "knee.body.end_moment_nm",
        "{}",
        report["sensitivity"]
    );
    assert_eq!(first["stop_separation"], 1.0);
    // The worst are the stopped ones, each with its profile written.
    let worst = &report["worst"][0];
    assert!(worst["why"]
        .as_str()
        .unwrap()
        .starts_with("supervisor stop SAFE-004"));
    assert!(Path::new(worst["profile"].as_str().unwrap()).is_file());
    // --keep stopped: the full recording of each stopped patient, ending
    // as its run in the trial did.
    let kept = dir.join("recordings");
    for k in rows.iter().filter(|r| r[o] != "completed").map(|r| &r[0]) {
        let session = only_session(&kept.join(format!("patient-{k}")));
        assert_eq!(manifest(&session)["outcome"]["code"], "safety_stop");
        assert!(events(&session).iter().any(|e| e["type"] == "stop_reached"));
    }
    assert_eq!(
        std::fs::read_dir(&kept).unwrap().count(),
        stopped.len(),
        "the stopped patients' recordings, no more"
    );
    assert!(report["context_of_use"]
        .as_str()
        .unwrap()
        .contains("not clinical evidence"));
}

#[test]
fn a_worst_patient_s_printed_command_reproduces_its_run() {
    let (out, dir) = trial(
        "trial-repro",
        &[STRETCH, "--population", SPLIT, "-n", "16", "--json"],
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let (head, rows) = csv(&dir);
    for worst in report["worst"].as_array().unwrap().iter().take(2) {
        let command = worst["command"].as_str().unwrap();
        let mut words = command.split_whitespace();
        assert_eq!(words.next(), Some("thera"));
        let mut args: Vec<&str> = words.collect();
        let out = scratch("trial-repro-again").display().to_string();
        args.extend(["--json", "--out", out.as_str()]);
        let o = thera().args(&args).output().unwrap();
        let again: serde_json::Value = serde_json::from_slice(&o.stdout)
            .unwrap_or_else(|_| panic!("{command}: {}", String::from_utf8_lossy(&o.stderr)));
        let row = &rows[worst["index"].as_u64().unwrap() as usize];
        assert_eq!(
            again["outcome"]["code"],
            row[col(&head, "outcome")].as_str()
        );
        assert_eq!(
            again["duration_s"].as_f64().unwrap(),
            row[col(&head, "duration_s")].parse::<f64>().unwrap()
        );
        for m in again["devices"][0]["metrics"].as_array().unwrap() {
            let name = format!("knee.{}", m["name"].as_str().unwrap());
            let cell: f64 = row[col(&head, &name)].parse().unwrap();
            let v = m["value"].as_f64().unwrap_or(f64::NAN);
            assert!(
                v == cell || (v.is_nan() && cell.is_nan()),
                "{name}: {v} again, {cell} in the trial"
            );
        }
        for l in again["devices"][0]["limits"].as_array().unwrap() {
            let name = format!("knee.margin.{}", l["channel"].as_str().unwrap());
            let cell: f64 = row[col(&head, &name)].parse().unwrap();
            assert_eq!(l["margin"].as_f64().unwrap(), cell, "{name}");
        }
    }
}

#[test]
fn bad_populations_are_refused_before_anything_runs() {
    let dir = scratch("trial-bad");
    let cases: &[(&str, &str)] = &[
        (
            "size = 3\nseed = 1\n[vary]\n\"knee.body.stiffness\" = { dist = \"uniform\", min = 1.0, max = 2.0 }\n",
            "patient 0: patient profile <built-in default>: [knee.body] unknown field `stiffness`",
        ),
        (
            "size = 3\nseed = 1\n[vary]\n\"ankle.body.mass_kg\" = { dist = \"uniform\", min = 1.0, max = 2.0 }\n",
            "[ankle] is for a device kind the protocol does not use (it uses knee)",
        ),
        (
            "size = 3\nseed = 1\n[vary]\n\"knee.body.mass_kg\" = { dist = \"uniform\", min = 10.0, max = 40.0 }\n",
            "is out of range: accepts 1 to 15",
        ),
        (
            "size = 3\nseed = 1\n[vary]\n\"knee.body.mass_kg\" = { dist = \"beta\", a = 1.0 }\n",
            "unknown variant `beta`, expected one of `fixed`, `uniform`, `normal`, `lognormal`, `choice`",
        ),
        ("size = 0\nseed = 1\n", "size = 0: a population of 1 patient or more is accepted"),
    ];
    for (i, (text, want)) in cases.iter().enumerate() {
        let file = dir.join(format!("bad-{i}.toml"));
        std::fs::write(&file, text).unwrap();
        let out = dir.join(format!("out-{i}"));
        let o = run(&[
            "trial",
            STRETCH,
            "--population",
            file.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{err}");
        assert!(err.contains(want), "{err}\n  should say: {want}");
        let written = std::fs::read_dir(&out).map_or(0, |d| d.count());
        assert_eq!(written, 0, "nothing is written for a refused population");
    }
}

#[test]
fn ctrl_c_stops_a_trial_cleanly_with_the_report_of_what_finished_marked_partial() {
    let out = scratch("trial-sigint");
    let child = thera()
        .args([
            "trial",
            STRETCH,
            "--population",
            SPLIT,
            "-n",
            "1000",
            "--json",
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Some patients in (a thousand take far longer than this).
    std::thread::sleep(std::time::Duration::from_millis(2500));
    let pid = child.id().to_string();
    assert!(std::process::Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap()
        .success());
    let o = child.wait_with_output().unwrap();
    assert_eq!(
        o.status.code(),
        Some(6),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(report["partial"], true);
    let runs = report["runs"].as_u64().unwrap();
    assert!(runs < 1000, "{runs}");
    let dir = only_session(&out);
    assert!(read(&dir.join("report.txt")).contains("PARTIAL"));
    assert_eq!(
        csv(&dir).1.len() as u64,
        runs,
        "every finished patient, no more"
    );
    assert_eq!(read(&dir.join("runs.jsonl")).lines().count() as u64, runs);
}

#[test]
fn every_shipped_population_runs_with_its_protocol() {
    for (protocol, population) in [
        ("knee_progressive_stretch", "stiff_knees"),
        ("ankle_range", "sprained_ankles"),
        ("balance_beam_walking", "beam_walkers"),
        ("moonwalker_supported_walking", "supported_walkers"),
    ] {
        let p = format!("protocols/{protocol}.rhai");
        let pop = format!("protocols/populations/{population}.toml");
        let (out, dir) = trial(
            &format!("trial-shipped-{population}"),
            &[&p, "--population", &pop, "-n", "2", "--json"],
        );
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(report["runs"], 2, "{population}");
        assert_eq!(csv(&dir).1.len(), 2, "{population}");
        assert!(
            !report["devices"][0]["metrics"]
                .as_array()
                .unwrap()
                .is_empty(),
            "{population}: the device's metrics"
        );
    }
}

/// The count of a progress line `[###   ] K/N  R patients/s  T s left`.
fn progress_count(screen: &str, total: u64) -> Option<u64> {
    let line = screen.lines().rev().find(|l| l.contains("patients/s"))?;
    let field = line
        .split_whitespace()
        .find(|w| w.ends_with(&format!("/{total}")))?;
    let count = field.rsplit(']').next()?.split('/').next()?;
    count.parse().ok()
}

#[test]
// Watching another process needs the wall clock.
#[allow(clippy::disallowed_methods)]
fn on_a_terminal_a_trial_shows_count_rate_and_time_left_and_then_its_report() {
    let out = scratch("trial-progress");
    let total = 60;
    let script = format!(
        "cd '{}' && '{}' trial tui/benches/trial/knee_10min.rhai --population protocols/populations/stiff_knees.toml -n {total} --jobs 2 --out '{}'; echo THERA-EXITED:$?; sleep 60",
        root().display(),
        thera_bin().display(),
        out.display()
    );
    let tmux = Tmux::start(
        &format!("thera-trial-{}", std::process::id()),
        120,
        40,
        &script,
    );
    // Watch the bar while the patients run.
    let mut counts = Vec::new();
    let t0 = std::time::Instant::now();
    let end = loop {
        let screen = tmux.screen();
        if screen.contains("THERA-EXITED:") {
            break screen;
        }
        if let Some(k) = progress_count(&screen, total) {
            counts.push(k);
        }
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(600),
            "the trial did not end; the pane shows:\n{screen}"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    assert!(end.contains("THERA-EXITED:0"), "{end}");
    // The bar counted on while it ran, never back, and ended full.
    assert!(
        counts.iter().any(|&k| k > 0 && k < total),
        "no count between 0 and {total} was seen: {counts:?}"
    );
    assert!(counts.windows(2).all(|w| w[0] <= w[1]), "{counts:?}");
    let history = tmux.history();
    assert_eq!(progress_count(&history, total), Some(total), "{history}");
    let bar = history
        .lines()
        .find(|l| l.contains(&format!("] {total}/{total}")))
        .unwrap_or_else(|| panic!("no full bar:\n{history}"));
    assert!(bar.starts_with(&format!("[{}]", "#".repeat(30))), "{bar}");
    assert!(
        bar.contains("patients/s") && bar.contains("s left"),
        "{bar}"
    );
    // The report follows on its own lines, and names the trial's directory.
    assert!(history.contains("Context of use"), "{history}");
    let dir = only_session(&out);
    assert!(
        history.contains(&format!("trial      {}", dir.display())),
        "{history}"
    );
}
