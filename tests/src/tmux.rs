//! A tmux session for the end-to-end tests that drive a terminal program:
//! start it detached at a given size, read the screen (and its scrollback),
//! send keys, wait for text. `.ci/run` installs tmux. The session is killed
//! however the test ends.

use std::process::Command;
use std::time::{Duration, Instant};

/// A detached tmux session, killed when dropped.
pub struct Tmux {
    name: String,
}

impl Tmux {
    /// A detached `width`×`height` session `name` running the shell
    /// command `script`.
    pub fn start(name: &str, width: u16, height: u16, script: &str) -> Tmux {
        let tmux = Tmux {
            name: name.to_string(),
        };
        let (w, h) = (width.to_string(), height.to_string());
        let started = Command::new("tmux")
            .args(["new-session", "-d", "-s", name, "-x", &w, "-y", &h, script])
            .status()
            .expect("tmux runs (`.ci/run` installs it)");
        assert!(started.success(), "tmux new-session {name}");
        tmux
    }

    /// The session's name (its target for tmux commands).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Run `tmux ARGS`; its standard output.
    pub fn cmd(&self, args: &[&str]) -> String {
        let o = Command::new("tmux")
            .args(args)
            .output()
            .expect("tmux runs (`.ci/run` installs it)");
        String::from_utf8_lossy(&o.stdout).into_owned()
    }

    /// The pane as it shows now.
    pub fn screen(&self) -> String {
        self.cmd(&["capture-pane", "-p", "-t", &self.name])
    }

    /// The pane with its scrollback (what scrolled off the top).
    pub fn history(&self) -> String {
        self.cmd(&["capture-pane", "-p", "-S", "-", "-t", &self.name])
    }

    /// Send `k` as keys (tmux's key names).
    pub fn keys(&self, k: &str) {
        self.cmd(&["send-keys", "-t", &self.name, k]);
    }

    /// The screen once it shows `what`; fails the test after `secs` seconds
    /// with what it shows instead.
    // Waiting on another process needs the wall clock.
    #[allow(clippy::disallowed_methods)]
    pub fn wait_for(&self, what: &str, secs: u64) -> String {
        let t0 = Instant::now();
        loop {
            let s = self.screen();
            if s.contains(what) {
                return s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(secs),
                "`{what}` did not appear within {secs} s; the pane shows:\n{s}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["kill-session", "-t", &self.name])
            .output();
    }
}
