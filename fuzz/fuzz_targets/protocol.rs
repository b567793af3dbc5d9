//! Fuzz target: any bytes as a protocol file, through the protocol loader
//! (size, encoding, parse, name and parameter checks) and, when it is
//! accepted, the sandboxed script host driving simulated devices in a
//! dry-run bounded to 20 s of virtual time. Whatever the input, the session
//! ends in an outcome or a clear error: a panic on any thread aborts the
//! process (libFuzzer reports it), and libFuzzer's `-timeout` catches a
//! hang beyond the sandbox's limits.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use thera_devices::SimRegistry;
use thera_engine::prepare::SessionOptions;
use thera_engine::session::{run_session, SessionControls};

/// This process's scratch directory, made once.
fn scratch() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("thera-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("scratch directory");
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let dir = scratch();
    let path = dir.join("protocol.rhai");
    std::fs::write(&path, data).expect("protocol file written");
    let mut opts = SessionOptions::new(&path);
    opts.max_duration_s = 20.0;
    // Recorded to a scratch directory that the session removes itself.
    opts.out_root = None;
    // A clear error (rejected, unreadable, not UTF-8) or an outcome: both
    // fine; the target only looks for panics and hangs.
    let _ = run_session(&opts, &SimRegistry, &SessionControls::default(), None);
});
