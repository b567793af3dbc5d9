//! Checks of the HTML pages Thera writes, with implementations no one here
//! wrote: html5lib's strict parser (the WHATWG parsing algorithm) and
//! headless Chromium. `.ci/run` installs both.

use std::path::Path;
use std::process::Command;

use crate::scratch;

/// html5lib's strict parser finds no parse error in `page`.
pub fn assert_parses(page: &Path) {
    let o = Command::new("python3")
        .args([
            "-c",
            "import sys, html5lib\nhtml5lib.HTMLParser(strict=True, namespaceHTMLElements=False).parse(open(sys.argv[1], 'rb'))",
        ])
        .arg(page)
        .output()
        .expect("python3 runs (`.ci/run` installs html5lib)");
    assert!(
        o.status.success(),
        "{} is not valid HTML: {}",
        page.display(),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// No element or style that fetches anything: the page stands alone.
pub fn assert_self_contained(page: &str) {
    for fetch in [
        "src=", "href=", "url(", "@import", "<link", "<script", "<iframe", "<object", "<embed",
        "<img",
    ] {
        assert!(!page.contains(fetch), "the page has `{fetch}`");
    }
    // The one URL is SVG's namespace: a name, not a resource.
    assert_eq!(
        page.matches("http").count(),
        page.matches(r#"xmlns="http://www.w3.org/2000/svg""#)
            .count(),
        "a URL other than SVG's namespace"
    );
}

/// Chromium, headless: a screenshot of `page` to `png`, and the console
/// lines it logged (a page's errors, a resource it could not load).
pub fn chromium(page: &Path, png: &Path) -> Vec<String> {
    let bin = ["chromium", "chromium-browser"]
        .into_iter()
        .find(|b| {
            Command::new(b)
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success())
        })
        .expect("chromium runs (`.ci/run` installs it)");
    let profile = scratch(&format!(
        "chromium-profile-{}",
        png.file_stem().unwrap_or_default().to_string_lossy()
    ));
    let o = Command::new(bin)
        .args([
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--no-first-run",
            "--enable-logging=stderr",
            "--v=0",
            "--window-size=1000,3000",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", png.display()))
        .arg(format!("file://{}", page.display()))
        .output()
        .expect("chromium runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stderr)
        .lines()
        .filter(|l| l.contains(":CONSOLE") || l.contains("Failed to load resource"))
        .map(String::from)
        .collect()
}
