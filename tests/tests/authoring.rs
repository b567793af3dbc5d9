//! Authoring protocols end to end: the editor definitions and the Markdown
//! reference of `thera api`, read off the engine's own registration.

#![allow(clippy::unwrap_used)]

use thera_engine::device::DeviceKind;
use thera_engine::script::reference;
use thera_tests::*;

thera_tests::binary_helpers!();

fn kinds() -> Vec<&'static dyn DeviceKind> {
    thera_devices::DEVICES.iter().map(|d| d.0).collect()
}

/// `docs/api.md` is what `thera api --markdown` writes; `THERA_BLESS=1`
/// rewrites it.
#[test]
fn docs_api_md_is_what_thera_api_markdown_writes() {
    let o = run(&["api", "--markdown"]);
    assert!(o.status.success());
    let written = String::from_utf8(o.stdout).unwrap();
    assert_eq!(written, reference::markdown(&kinds()));
    let path = root().join("docs/api.md");
    if std::env::var_os("THERA_BLESS").is_some() {
        std::fs::write(&path, &written).unwrap();
    }
    let kept = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        kept == written,
        "docs/api.md is out of date with the script API: run `cargo run -p thera -- api --markdown > docs/api.md` (or THERA_BLESS=1 cargo test -p thera --test authoring)"
    );
}

/// One declaration of a definition file: `fn [get|set] NAME(PARAMS) [-> TYPE];`,
/// `op OP(TYPES) -> TYPE;`, `module NAME;` — the grammar of the files Rhai
/// writes (its own built-in ones are held to it as well).
fn parse_declaration(line: &str) -> Result<(), String> {
    fn ident(s: &str) -> bool {
        !s.is_empty()
            && s.chars()
                .all(|c| c.is_alphanumeric() || c == '_' || c == '$')
            && !s.starts_with(|c: char| c.is_ascii_digit())
    }
    fn ty(s: &str) -> bool {
        let s = s.trim();
        if s == "?" || s == "()" || s == "..." {
            return true;
        }
        if let Some(inner) = s.strip_prefix("&mut ") {
            return ty(inner);
        }
        match s.split_once('<') {
            Some((head, rest)) => {
                ident(head) && rest.ends_with('>') && rest[..rest.len() - 1].split(',').all(ty)
            }
            None => ident(s),
        }
    }
    fn param(p: &str) -> bool {
        let p = p.trim().trim_start_matches("...");
        match p.split_once(':') {
            Some((name, t)) => ident(name.trim()) && ty(t),
            None => ty(p),
        }
    }
    let l = line.trim();
    let Some(body) = l.strip_suffix(';') else {
        return Err("no closing `;`".into());
    };
    if let Some(name) = body.strip_prefix("module ") {
        return if ident(name.trim()) {
            Ok(())
        } else {
            Err("module name".into())
        };
    }
    let (head, rest) = if let Some(r) = body.strip_prefix("fn ") {
        let r = r
            .strip_prefix("get ")
            .or_else(|| r.strip_prefix("set "))
            .unwrap_or(r);
        let (name, rest) = r.split_once('(').ok_or("no `(`")?;
        if !ident(name.trim()) {
            return Err(format!("function name `{name}`"));
        }
        ("fn", rest)
    } else if let Some(r) = body.strip_prefix("op ") {
        let (_, rest) = r.split_once('(').ok_or("no `(`")?;
        ("op", rest)
    } else {
        return Err("not fn, op or module".into());
    };
    // The parameters end at the `)` that closes the `(`.
    let mut depth = 1;
    let close = rest
        .char_indices()
        .find(|&(_, c)| {
            depth += match c {
                '(' => 1,
                ')' => -1,
                _ => 0,
            };
            depth == 0
        })
        .map(|(i, _)| i)
        .ok_or("no `)`")?;
    let (params, ret) = (&rest[..close], &rest[close + 1..]);
    if !params.trim().is_empty() && !params.split(',').all(param) {
        return Err(format!("{head} parameters `{params}`"));
    }
    let ret = ret.trim();
    if !ret.is_empty() {
        let t = ret.strip_prefix("->").ok_or("not `-> type`")?.trim();
        if !ty(t) {
            return Err(format!("return type `{t}`"));
        }
    }
    Ok(())
}

/// Every line of a definition file: a comment, blank, or a declaration
/// that parses; (declaration, the doc comment just above it).
fn parse_file(name: &str, text: &str) -> Vec<(String, Vec<String>)> {
    let mut out = Vec::new();
    let mut doc = Vec::new();
    let mut in_block = false;
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if in_block {
            in_block = !l.ends_with("*/");
            continue;
        }
        if l.starts_with("/**") {
            in_block = !l.ends_with("*/");
            continue;
        }
        if let Some(d) = l.strip_prefix("///") {
            doc.push(d.trim().to_string());
            continue;
        }
        if l.is_empty() || l.starts_with("//") {
            if l.is_empty() {
                doc.clear();
            }
            continue;
        }
        if let Err(e) = parse_declaration(l) {
            panic!("{name}:{}: does not parse ({e}): {l}", i + 1);
        }
        out.push((l.to_string(), std::mem::take(&mut doc)));
    }
    out
}

/// `thera api --definitions DIR` writes definition files that parse (Rhai's
/// own built-in files by the same grammar), and every function and property
/// the engine registers is declared in them, with its documentation: the
/// device handle's every telemetry channel, parameter (unit, range,
/// default), mode, and each motion primitive with its named parameters.
#[test]
fn the_editor_definitions_declare_every_registered_function_with_its_doc() {
    let dir = scratch("definitions");
    let o = run(&["api", "--definitions", &dir.display().to_string()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "__builtin-operators__.d.rhai",
            "__builtin__.d.rhai",
            "__static__.d.rhai"
        ]
    );
    let mut decls = Vec::new();
    for n in &names {
        let text = std::fs::read_to_string(dir.join(n)).unwrap();
        assert!(text.starts_with("module static;"), "{n}");
        decls.extend(parse_file(n, &text));
    }
    let fns = reference::functions(&kinds());
    assert!(fns.len() > 40, "{}", fns.len());
    for f in &fns {
        let head = match f.accessor {
            "get" => format!("fn get {}(", f.name),
            "set" => format!("fn set {}(", f.name),
            "index get" => "fn index$get$(".to_string(),
            "index set" => "fn index$set$(".to_string(),
            // An operator (`**`) is declared by its operand types.
            _ if !f.name.starts_with(|c: char| c.is_alphabetic()) => format!("op {}(", f.name),
            _ => format!("fn {}(", f.name),
        };
        let params: Vec<&str> = if head.starts_with("op ") {
            f.params
                .iter()
                .map(|p| p.rsplit(": ").next().unwrap_or(p))
                .collect()
        } else {
            f.params.iter().map(String::as_str).collect()
        };
        let sig = format!("{head}{})", params.join(", "));
        let found = decls
            .iter()
            .find(|(d, _)| d.starts_with(&sig))
            .unwrap_or_else(|| panic!("`{sig}` is not declared"));
        assert!(!f.doc.is_empty(), "{sig} has no documentation");
        // Rhai writes no comments above an operator's declaration; its
        // documentation is in docs/api.md (the test above).
        if !head.starts_with("op ") {
            assert_eq!(found.1, f.doc, "{sig}: its documentation");
        }
    }
    // The device kinds in full: each channel, parameter, mode, primitive.
    let doc_of = |accessor: &str, name: &str| -> String {
        fns.iter()
            .filter(|f| f.accessor == accessor && f.name == name)
            .flat_map(|f| f.doc.clone())
            .collect::<Vec<_>>()
            .join("\n")
    };
    for k in kinds() {
        let s = k.spec();
        for i in 0..s.telemetry_len() {
            let (name, unit, _) = s.telemetry_column(i);
            let d = doc_of("get", name);
            assert!(
                d.contains(&format!("{}: ", s.kind)) && d.contains(unit),
                "{name}: {d}"
            );
        }
        for p in s.params {
            let d = doc_of("get", p.name);
            let want = format!(
                "{}: parameter, {}, {} to {}, default {}",
                s.kind, p.unit, p.min, p.max, p.default
            );
            assert!(d.contains(&want), "{}: {d}", p.name);
            assert!(!doc_of("set", p.name).is_empty(), "{} is settable", p.name);
        }
        let modes = doc_of("get", "mode");
        for m in s.modes {
            assert!(modes.contains(m.name), "mode {}", m.name);
        }
        for p in s.primitives {
            let params: Vec<String> = std::iter::once("dev: Device".to_string())
                .chain(p.args.iter().map(|a| format!("{a}: float")))
                .collect();
            assert!(
                fns.iter().any(|f| f.name == p.name && f.params == params),
                "{}.{}({:?})",
                s.kind,
                p.name,
                params
            );
        }
    }
    // Telemetry is read-only, and its setter says so.
    assert!(doc_of("set", "angle").starts_with("Read-only"));
    assert!(!doc_of("set", "stiffness").starts_with("Read-only"));
}

/// The grammar check refuses what is not a declaration.
#[test]
fn the_definitions_grammar_refuses_what_is_not_a_declaration() {
    for bad in [
        "fn device(name: String) -> Device",
        "fn (x: int);",
        "fn f(x: );",
        "let x = 1;",
        "fn f(x: int) => int;",
        "fn f(x: Vec<int);",
        "fn f(x: int) -> Vec<;",
        "fn f(x: int) -> ;",
    ] {
        assert!(parse_declaration(bad).is_err(), "{bad}");
    }
    for good in [
        "fn device(name: String) -> Device;",
        "fn get angle(this: Device) -> float;",
        "fn call(fn_ptr: FnPtr, ...args: ?) -> ?;",
        "op ==(int, int) -> bool;",
        "fn contains(range: Range<int>, value: int) -> bool;",
        "module static;",
        "fn abort(reason: ?) -> ();",
    ] {
        assert!(parse_declaration(good).is_ok(), "{good}");
    }
}

/// `thera new KIND FILE` writes a starter that passes `thera check` and
/// dry-runs clean — completed, no safety event, no clamp — with every
/// shipped patient of its kind; it never overwrites a file.
#[test]
fn a_starter_of_each_kind_checks_and_dry_runs_clean_with_the_kind_s_patients() {
    let dir = scratch("starters");
    for k in kinds() {
        let kind = k.spec().kind;
        let file = dir.join(format!("{kind}.rhai"));
        let f = file.display().to_string();
        let o = run(&["new", kind, &f]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = std::fs::read_to_string(&file).unwrap();
        assert!(text.starts_with("//! Starter:"), "{kind}");
        let o = run(&["check", &f, "--deny-warnings"]);
        assert!(
            o.status.success(),
            "{kind}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let patients: Vec<_> = thera_tests::patients()
            .into_iter()
            .filter(|p| fits(&file, p))
            .collect();
        assert!(!patients.is_empty(), "{kind} has shipped patients");
        for p in patients {
            let o = run(&[
                "dry-run",
                &f,
                "--patient",
                &p.display().to_string(),
                "--json",
            ]);
            let out = String::from_utf8_lossy(&o.stdout);
            assert!(o.status.success(), "{kind} {}: {out}", p.display());
            let r: serde_json::Value = serde_json::from_str(&out).unwrap();
            assert_eq!(r["outcome"]["code"], "completed", "{kind} {}", p.display());
            assert_eq!(
                r["safety"].as_array().map_or(0, |s| s
                    .iter()
                    .filter(|l| l["kind"] == "safety"
                        || l["kind"] == "clamped"
                        || l["kind"] == "command_clamp")
                    .count()),
                0,
                "{kind} {}: {out}",
                p.display()
            );
        }
        // Never overwritten: the file stays as it was.
        std::fs::write(&file, "// mine\n").unwrap();
        let o = run(&["new", kind, &f]);
        assert_eq!(o.status.code(), Some(1));
        assert!(String::from_utf8_lossy(&o.stderr).contains("never overwrites"));
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "// mine\n");
    }
    let o = run(&["new", "elbow", &dir.join("e.rhai").display().to_string()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("starters: knee, balance, moonwalker, ankle")
    );
}

/// The lint block `thera check` prints for a protocol: its stderr up to the
/// line that counts the findings (what the dry-run says after is not the
/// lints').
fn lint_block(stderr: &str) -> String {
    let mut out = String::new();
    for line in stderr.lines() {
        out.push_str(line);
        out.push('\n');
        if line.contains(" lint error(s), ") {
            return out;
        }
    }
    String::new()
}

/// Each lint has a fixture (`tests/fixtures/lint/CODE.rhai`) and its
/// expected output (`CODE.expected`: the code, file:line:column, the source
/// line and a caret, why and how to fix); `THERA_BLESS=1` rewrites them.
/// `--deny-warnings` turns warnings into a failure (exit 2); an error fails
/// without it; `// thera: allow(CODE)` on the line above silences one.
#[test]
fn each_lint_has_its_fixture_and_its_expected_output() {
    let dir = root().join("tests/fixtures/lint");
    let mut codes = Vec::new();
    for f in list(&dir, "rhai") {
        let code = f.file_stem().unwrap().to_string_lossy().into_owned();
        let rel = format!("tests/fixtures/lint/{code}.rhai");
        let o = run(&["check", &rel, "--deny-warnings"]);
        let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
        let block = lint_block(&stderr);
        let expected = dir.join(format!("{code}.expected"));
        if std::env::var_os("THERA_BLESS").is_some() {
            std::fs::write(&expected, &block).unwrap();
        }
        assert_eq!(
            block,
            std::fs::read_to_string(&expected).unwrap_or_default(),
            "{rel}: its lint output; the whole stderr:\n{stderr}"
        );
        if code == "allowed" {
            assert!(block.is_empty(), "{stderr}");
            assert_eq!(o.status.code(), Some(0), "{stderr}");
            continue;
        }
        // The fixture shows its own lint, at a place, with a caret and a fix.
        assert!(block.contains(&format!("[{code}]: ")), "{block}");
        assert!(block.contains(&format!("{rel}:")), "{block}");
        assert!(
            block.contains("^\n") && block.contains("  = help: "),
            "{block}"
        );
        assert_ne!(o.status.code(), Some(0), "{rel}: denied");
        codes.push(code);
    }
    let want = [
        "E001", "E002", "W001", "W002", "W003", "W004", "W005", "W006", "W007",
    ];
    assert_eq!(codes, want, "a fixture for every lint");
    // The patient's range counts: a target within the protocol's limit but
    // beyond the stiff knee's is outside the envelope in force.
    let dir = scratch("lint-patient");
    let f = dir.join("p.rhai");
    std::fs::write(
        &f,
        "let knee = device(\"knee\");\nknee.limit(\"angle\", 0.0, 100.0);\nknee.mode = \"position\";\nknee.move_to(90.0, 30.0);\n",
    )
    .unwrap();
    let o = run(&[
        "check",
        &f.display().to_string(),
        "--patient",
        "protocols/patients/stiff_knee.toml",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("warning[W005]: knee.move_to target 90 deg lies outside the angle envelope in force here, 0 .. 80 deg (hardware -5 .. 120, patient -3 .. 80, this protocol 0 .. 100)"),
        "{err}"
    );
    // A name assigned again holds no value the text decides: not judged.
    std::fs::write(
        &f,
        "let knee = device(\"knee\");\nknee.limit(\"angle\", 0.0, 80.0);\nknee.mode = \"position\";\nlet x = 10.0;\nlet y = 95.0;\nx = 95.0;\nknee.move_to(x, 30.0);\nknee.move_to(y, 30.0);\n",
    )
    .unwrap();
    let o = run(&["check", &f.display().to_string()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.matches("warning[W005]").count(), 1, "{err}");
    assert!(
        err.contains(":8:14: warning[W005]: knee.move_to target 95 deg"),
        "{err}"
    );
    // Warnings fail only when denied; an error fails regardless.
    assert_eq!(
        run(&["check", "tests/fixtures/lint/W005.rhai"])
            .status
            .code(),
        Some(0)
    );
    assert_ne!(
        run(&["check", "tests/fixtures/lint/E001.rhai"])
            .status
            .code(),
        Some(0)
    );
}

/// Every shipped protocol and every starter passes `thera check
/// --deny-warnings`, and the check prints the protocol's duration and
/// phases from its dry-run.
#[test]
fn every_shipped_protocol_passes_check_with_warnings_denied() {
    for p in protocols() {
        let o = run(&["check", &p.display().to_string(), "--deny-warnings"]);
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            o.status.success(),
            "{}: {}{}",
            p.display(),
            out,
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(out.contains(" s simulated, "), "{out}");
        assert!(out.contains("\n  phase "), "the phases:\n{out}");
    }
}
