//! The session index end to end: every dry-run adds its session at its end;
//! a patient's sessions come back in order with each assessment session by
//! session, so that a parameter changed from one session to the next shows
//! in the trend; importing twice changes nothing; a deleted index loses
//! nothing an import of the recordings does not rebuild.

#![allow(clippy::unwrap_used)]

use std::path::Path;

use thera_tests::html::{assert_parses, assert_self_contained, chromium};
use thera_tests::*;

thera_tests::binary_helpers!();

const STRETCH: &str = "protocols/knee_progressive_stretch.rhai";

/// A stiff knee named `p-0042`, written into `dir`.
fn patient(dir: &Path) -> String {
    let p = dir.join("p-0042.toml");
    std::fs::write(
        &p,
        "id = \"p-0042\"\nname = \"stiff knee, week by week\"\n[knee.limits]\nangle = [-3.0, 80.0]\n[knee.body]\nflexion_end_deg = 55.0\nend_moment_nm = 8.0\n",
    )
    .unwrap();
    p.display().to_string()
}

/// Three dry-runs of the stretch for `profile` into `out/sessions`, with
/// the resistance at 4, 8 and 12 Nm; the sessions' directory.
fn stretch_sessions(out: &Path, profile: &str) -> String {
    let o = out.join("sessions").display().to_string();
    for r in ["4", "8", "12"] {
        let set = format!("resistance_nm={r}");
        ok(&run(&[
            "dry-run",
            STRETCH,
            "--patient",
            profile,
            "--set",
            &set,
            "--out",
            &o,
        ]));
    }
    o
}

fn ok(o: &std::process::Output) -> String {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The values of one assessment's row of `thera history`.
fn row(history: &str, name: &str) -> Vec<f64> {
    let line = history
        .lines()
        .find(|l| l.trim_start().starts_with(name))
        .unwrap_or_else(|| panic!("no row {name}:\n{history}"));
    line.split_whitespace()
        .skip(2)
        .map(|v| v.parse().unwrap())
        .collect()
}

#[test]
fn sessions_are_indexed_at_their_end_and_a_changed_parameter_shows_in_the_trend() {
    let out = scratch("history-trend");
    let profile = patient(&out);
    stretch_sessions(&out, &profile);
    let db = out.join("sessions/thera.db");
    assert!(db.exists(), "the index beside the recordings");
    let h = ok(&run(&[
        "history",
        "p-0042",
        "--db",
        &db.display().to_string(),
    ]));
    assert!(
        h.contains("patient    p-0042 (stiff knee, week by week), 3 sessions"),
        "{h}"
    );
    // In order of the sessions, each with the parameter it ran with.
    let at: Vec<usize> = [
        "resistance_nm=4.0",
        "resistance_nm=8.0",
        "resistance_nm=12.0",
    ]
    .iter()
    .map(|p| h.find(p).unwrap_or_else(|| panic!("{p}:\n{h}")))
    .collect();
    assert!(at[0] < at[1] && at[1] < at[2], "{h}");
    assert_eq!(h.matches(" simulated ").count(), 3, "{h}");
    // More resistance allowed, the knee stretched further: the ROM reached
    // rises session by session.
    let rom = row(&h, "knee.rom_max_deg [deg]");
    assert_eq!(rom.len(), 3);
    assert!(rom[0] < rom[1] && rom[1] < rom[2], "{rom:?}");
    // And the resistance held at the end of that range rises with it.
    let end = row(&h, "knee.end_resistance_nm [Nm]");
    assert_eq!(end.len(), 3);
    assert!(end[0] < end[1] && end[1] < end[2], "{end:?}");
    let end_at = row(&h, "knee.end_resistance_angle_deg [deg]");
    for (a, r) in end_at.iter().zip(&rom) {
        assert!((a - r).abs() < 1.0, "held at the end reached: {a} and {r}");
    }
    // As each session's own report gave it.
    let sessions = thera_tests::list_dirs(&out.join("sessions"));
    let first = manifest(&sessions[0]);
    assert_eq!(first["patient"]["id"], "p-0042");

    // The history page: the sessions, and one trend a assessment with a
    // point a session, told apart as simulated.
    let page = out.join("p-0042.html");
    let o = run(&[
        "history",
        "p-0042",
        "--db",
        &db.display().to_string(),
        "--html",
        &page.display().to_string(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&page).unwrap();
    assert_parses(&page);
    assert_self_contained(&text);
    let assessments = h.lines().filter(|l| l.starts_with("  knee.")).count();
    assert_eq!(text.matches(r#"<svg class="trend""#).count(), assessments);
    let rom = text
        .split(r#"data-assessment="knee.rom_max_deg""#)
        .nth(1)
        .and_then(|t| t.split("</svg>").next())
        .unwrap();
    assert_eq!(rom.matches(r#"<circle class="simulated""#).count(), 3);
    assert!(
        !text.contains(r#"class="hardware""#),
        "no session on hardware"
    );
    assert!(text.contains("resistance_nm=12.0"));
    let console = chromium(&page, &out.join("p-0042.png"));
    assert!(console.is_empty(), "{console:?}");
}

#[test]
fn importing_twice_changes_nothing_and_a_deleted_index_is_rebuilt_from_the_recordings() {
    let out = scratch("history-import");
    let profile = patient(&out);
    let o = out.join("sessions").display().to_string();
    for seed in ["1", "2"] {
        ok(&run(&[
            "dry-run",
            STRETCH,
            "--patient",
            &profile,
            "--seed",
            seed,
            "--out",
            &o,
        ]));
    }
    let db = out.join("sessions/thera.db");
    let d = db.display().to_string();
    let before = ok(&run(&["history", "p-0042", "--db", &d]));
    let import = |db: &str| {
        let o = run(&[
            "history",
            "import",
            &out.join("sessions").display().to_string(),
            "--db",
            db,
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    // Indexed at their end already: nothing new.
    assert!(import(&d).contains("imported   0 new, 2 already indexed, 0 skipped"));
    assert_eq!(ok(&run(&["history", "p-0042", "--db", &d])), before);
    // The index deleted: rebuilt from the recordings, the same.
    std::fs::remove_file(&db).unwrap();
    assert!(import(&d).contains("imported   2 new, 0 already indexed, 0 skipped"));
    assert_eq!(ok(&run(&["history", "p-0042", "--db", &d])), before);
    assert!(import(&d).contains("imported   0 new, 2 already indexed"));
}

#[test]
fn a_patient_with_no_session_is_told_which_patients_there_are() {
    let out = scratch("history-none");
    let profile = patient(&out);
    let o = out.join("sessions").display().to_string();
    ok(&run(&[
        "dry-run",
        STRETCH,
        "--patient",
        &profile,
        "--out",
        &o,
    ]));
    let db = out.join("sessions/thera.db").display().to_string();
    let r = run(&["history", "p-9999", "--db", &db]);
    let se = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{se}");
    assert!(
        se.contains("no session of patient `p-9999`")
            && se.contains("indexed patients: p-0042 (1)"),
        "{se}"
    );
    // No index there: said so, and none is made.
    let missing = out.join("elsewhere/thera.db");
    let r = run(&["history", "p-0042", "--db", &missing.display().to_string()]);
    let se = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{se}");
    assert!(se.contains("no session index at"), "{se}");
    assert!(!missing.exists() && !out.join("elsewhere").exists());
}

/// Sessions weeks apart (their recordings' start times set so, and indexed
/// by an import) are drawn against the calendar: a three-week break is
/// three times as wide as a week, and the axis is dated.
#[test]
fn sessions_weeks_apart_are_drawn_against_the_calendar() {
    let out = scratch("history-calendar");
    let profile = patient(&out);
    let o = stretch_sessions(&out, &profile);
    let days = [
        "2026-11-02T09:00:00Z",
        "2026-11-09T09:00:00Z",
        "2026-11-30T09:00:00Z",
    ];
    for (dir, day) in list_dirs(&out.join("sessions")).iter().zip(days) {
        let mut m = manifest(dir);
        m["started_utc"] = day.into();
        std::fs::write(
            dir.join("manifest.json"),
            serde_json::to_string_pretty(&m).unwrap(),
        )
        .unwrap();
    }
    let db = out.join("weeks.db").display().to_string();
    ok(&run(&["history", "import", &o, "--db", &db]));
    let page = out.join("weeks.html");
    ok(&run(&[
        "history",
        "p-0042",
        "--db",
        &db,
        "--html",
        &page.display().to_string(),
    ]));
    let text = std::fs::read_to_string(&page).unwrap();
    assert_parses(&page);
    let rom = text
        .split(r#"data-assessment="knee.rom_max_deg""#)
        .nth(1)
        .and_then(|t| t.split("</svg>").next())
        .unwrap();
    assert!(rom.contains(">date (UTC)</text>"), "{rom}");
    assert!(rom.contains(">Nov 9</text>"), "{rom}");
    let x: Vec<f64> = rom
        .split(r#"<circle class="simulated" cx=""#)
        .skip(1)
        .map(|p| p.split('"').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(x.len(), 3);
    assert!(((x[2] - x[1]) / (x[1] - x[0]) - 3.0).abs() < 0.02, "{x:?}");
    let console = chromium(&page, &out.join("weeks.png"));
    assert!(console.is_empty(), "{console:?}");
}
