//! One answer everywhere (contract 9): for each way a session can end in a
//! dry-run — completed, each kind of stop, and a stop whose safe state was
//! not measured in time — the verdict line, the outcome, the manifest, the
//! event log's end, the report page, the exit code, `thera check` and the
//! pre-flight of `thera run` say the same thing.

// Helpers here are not `#[test]` functions: allow unwrap for them too.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use thera_tests::{events, manifest, only_session, scratch};

thera_tests::binary_helpers!();

/// The verdict's first words.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Verdict {
    Within,
    Breached,
    NotSafe,
}

impl Verdict {
    fn prefix(self) -> &'static str {
        match self {
            Verdict::Within => "WITHIN LIMITS",
            Verdict::Breached => "LIMIT BREACHED",
            Verdict::NotSafe => "STOP NOT SAFE IN TIME",
        }
    }
}

struct Case {
    /// The protocol and its options.
    args: &'static [&'static str],
    code: &'static str,
    exit: i32,
    verdict: Verdict,
}

const CASES: &[Case] = &[
    Case {
        args: &["tests/fixtures/good/short_hold.rhai"],
        code: "completed",
        exit: 0,
        verdict: Verdict::Within,
    },
    Case {
        args: &["tests/fixtures/good/leg_drop.rhai"],
        code: "safety_stop",
        exit: 3,
        verdict: Verdict::Breached,
    },
    Case {
        args: &["tests/fixtures/bad/abort_in_try.rhai"],
        code: "aborted",
        exit: 4,
        verdict: Verdict::Within,
    },
    Case {
        args: &["tests/fixtures/bad/wrong_type.rhai"],
        code: "script_error",
        exit: 5,
        verdict: Verdict::Within,
    },
    Case {
        args: &["tests/fixtures/bad/infinite_loop.rhai"],
        code: "script_limit",
        exit: 5,
        verdict: Verdict::Within,
    },
    Case {
        args: &[
            "tests/fixtures/bad/endless_wait.rhai",
            "--max-duration",
            "30",
        ],
        code: "session_time_limit",
        exit: 7,
        verdict: Verdict::Within,
    },
    Case {
        args: &[
            "tests/fixtures/good/beam_end_mid_walk.rhai",
            "--patient",
            "protocols/patients/unsteady_walker.toml",
        ],
        code: "stop_not_safe",
        exit: 9,
        verdict: Verdict::NotSafe,
    },
];

fn text(o: &std::process::Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// `cmd` on the case's protocol and options, recording under `out` if given.
fn with<'a>(cmd: &[&'a str], case: &Case, out: Option<&'a str>) -> Vec<&'a str> {
    let mut a = cmd.to_vec();
    a.extend_from_slice(case.args);
    if let Some(out) = out {
        a.extend(["--out", out]);
    }
    a
}

/// The dry-run: exit code, verdict line, outcome line, manifest, report,
/// the event log's end and the session page.
fn dry_run_says(case: &Case, dir: &Path) {
    let out = dir.join("dry-run");
    std::fs::create_dir_all(&out).unwrap();
    let out_s = out.display().to_string();
    let o = run(&with(&["dry-run"], case, Some(&out_s)));
    let (so, se) = text(&o);
    let what = format!("{:?}\n{so}\n{se}", case.args);
    assert_eq!(o.status.code(), Some(case.exit), "exit code: {what}");
    let verdict = so
        .lines()
        .next()
        .and_then(|l| l.strip_prefix("verdict    "))
        .unwrap_or_else(|| panic!("no verdict line first: {what}"));
    assert!(
        verdict.starts_with(case.verdict.prefix()),
        "verdict: {what}"
    );
    assert_eq!(
        verdict.contains(Verdict::NotSafe.prefix()),
        case.verdict == Verdict::NotSafe,
        "only a stop not safe in time is called one: {what}"
    );
    let outcome = format!("outcome    {} — ", case.code);
    assert!(so.contains(&outcome), "outcome line: {what}");
    let s = only_session(&out);
    let m = manifest(&s);
    assert_eq!(m["outcome"]["code"], case.code, "manifest: {what}");
    assert_eq!(m["outcome"]["exit_code"], case.exit, "manifest: {what}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(s.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["verdict"]["text"], verdict, "report.json: {what}");
    assert_eq!(
        report["verdict"]["within_limits"],
        case.verdict == Verdict::Within,
        "report.json: {what}"
    );
    assert_eq!(report["outcome"]["code"], case.code, "report.json: {what}");
    let end = events(&s)
        .into_iter()
        .rfind(|e| e["type"] == "session_end")
        .unwrap_or_else(|| panic!("no session_end: {what}"));
    assert_eq!(end["outcome"], case.code, "events.jsonl: {what}");
    // The page's badge: green only for a completed session.
    let page = dir.join("page.html");
    let o = run(&[
        "report",
        &s.display().to_string(),
        "--html",
        &page.display().to_string(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{:?}", text(&o));
    let html = std::fs::read_to_string(&page).unwrap();
    let class = if case.code == "completed" {
        "ok"
    } else {
        "bad"
    };
    let badge = format!("<span class=\"outcome {class}\">{}</span>", case.code);
    assert!(html.contains(&badge), "no {badge} on the page: {what}");
}

/// `thera check`: ok exactly when the dry-run completed, and the dry-run's
/// exit code.
fn check_says(case: &Case) {
    let o = run(&with(&["check"], case, None));
    let (so, se) = text(&o);
    let what = format!("{:?}\n{so}\n{se}", case.args);
    assert_eq!(
        o.status.code(),
        Some(case.exit),
        "check's exit code: {what}"
    );
    let word = if case.exit == 0 {
        ": ok ("
    } else {
        ": FAILED ("
    };
    assert!(so.contains(word), "check says {word:?}: {what}");
}

/// The pre-flight of `thera run`: the session starts only after a dry-run
/// that completed; any other outcome refuses it (exit 2) with that outcome,
/// and nothing is recorded.
fn preflight_says(case: &Case, dir: &Path) {
    let out = dir.join("run");
    std::fs::create_dir_all(&out).unwrap();
    let out_s = out.display().to_string();
    let o = run(&with(&["run", "--headless", "--no-rt"], case, Some(&out_s)));
    let (so, se) = text(&o);
    let what = format!("{:?}\n{so}\n{se}", case.args);
    if case.exit == 0 {
        assert!(se.contains("pre-flight dry-run: ok"), "{what}");
        assert_eq!(o.status.code(), Some(0), "{what}");
        assert_eq!(
            manifest(&only_session(&out))["outcome"]["code"],
            "completed",
            "{what}"
        );
    } else {
        let refused = format!("pre-flight dry-run refused the session: {}", case.code);
        assert!(se.contains(&refused), "pre-flight: {what}");
        assert_eq!(o.status.code(), Some(2), "{what}");
        assert_eq!(
            std::fs::read_dir(&out).unwrap().count(),
            0,
            "a refused session records nothing: {what}"
        );
    }
}

fn one_answer(i: usize) {
    let case = &CASES[i];
    let dir = scratch(&format!("verdict-{}", case.code));
    dry_run_says(case, &dir);
    check_says(case);
    preflight_says(case, &dir);
}

#[test]
fn a_completed_session_says_so_everywhere() {
    one_answer(0);
}

#[test]
fn a_supervisor_stop_says_so_everywhere() {
    one_answer(1);
}

#[test]
fn an_abort_says_so_everywhere() {
    one_answer(2);
}

#[test]
fn a_script_error_says_so_everywhere() {
    one_answer(3);
}

#[test]
fn a_sandbox_limit_says_so_everywhere() {
    one_answer(4);
}

#[test]
fn the_time_limit_says_so_everywhere() {
    one_answer(5);
}

/// The beam-walking session that ends with the unsteady walker leaning on
/// the virtual end stop: the verdict said STOP NOT SAFE IN TIME while the
/// outcome said completed, exit 0, `check` ok and the pre-flight ok.
#[test]
fn a_stop_not_safe_in_time_says_so_everywhere() {
    one_answer(6);
}
