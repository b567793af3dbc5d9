//! Recording (contract 7). One directory per session:
//!
//! - `manifest.json`: protocol source and hash, parameters, devices and their
//!   envelopes, patient, seed, versions, outcome. Written before the first
//!   tick with outcome `unfinished`, rewritten atomically at the end, so a
//!   killed (`kill -9`) or crashed process leaves a manifest that says its
//!   session never finished, distinct from a stop on a signal it caught.
//! - `events.jsonl`: one JSON object per line (phases, logs, marks, parameter
//!   changes, safety events, the stop and its cause).
//! - `telemetry.csv`: `t[s]` then every channel as `device.channel[unit]`.
//!
//! The control path only sends messages ([`crate::rows`]); a recorder
//! thread ([`run_recorder`]) formats and writes them. The recorder flushes
//! at least every half second of wall time and at once after a safety event
//! (the loop hands over the rows it holds before any such event), so a
//! crash loses less than a second.
//!
//! | part | what it holds |
//! |------|---------------|
//! | this module | the session directory and the manifest's atomic writes |
//! | `recorder` | the recorder thread: telemetry CSV and event lines, flushes and syncs |
//! | [`read`] | a recording read back, for the session page and the replay |

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

pub mod read;
mod recorder;

pub use recorder::{
    push_fixed, record, run_recorder, RecorderStats, WrittenFiles, FLUSH_EVERY_S, SYNC_EVERY_BYTES,
};

/// Create a new, never-existing session directory under `root`.
pub fn create_session_dir(root: &Path, stem: &str, stamp: &str) -> std::io::Result<PathBuf> {
    std::fs::create_dir_all(root)?;
    let base = format!("{stamp}-{stem}");
    for n in 1..10_000 {
        let name = if n == 1 {
            base.clone()
        } else {
            format!("{base}-{n}")
        };
        let dir = root.join(name);
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
    Err(std::io::Error::other("no free session directory name"))
}

/// Write the manifest of a session's start (outcome "unfinished") as
/// pretty JSON to `dir/manifest.json`, atomically (a temporary file renamed
/// over it), without waiting for the disk: [`run_recorder`] syncs it as its
/// first step. The final manifest is written in two steps instead
/// ([`write_manifest_draft`] while the recorder syncs its files,
/// [`commit_manifest`] once they are on disk).
pub fn write_manifest(dir: &Path, value: &impl serde::Serialize) -> std::io::Result<()> {
    write_draft(dir, value, false)?;
    std::fs::rename(dir.join(MANIFEST_DRAFT), dir.join("manifest.json"))
}

/// The temporary name a manifest is written under before it replaces `manifest.json`.
const MANIFEST_DRAFT: &str = "manifest.json.tmp";

/// Write `value` to `dir/manifest.json.tmp` and force it to disk. The
/// manifest in force is untouched until [`commit_manifest`]: a crash in
/// between leaves the recording as it was (unfinished).
pub fn write_manifest_draft(dir: &Path, value: &impl serde::Serialize) -> std::io::Result<()> {
    write_draft(dir, value, true)
}

/// Put the draft written by [`write_manifest_draft`] in force: renamed over
/// `manifest.json`, and the directory forced to disk (the rename itself, and
/// the entries of the recording's other files).
pub fn commit_manifest(dir: &Path) -> std::io::Result<()> {
    std::fs::rename(dir.join(MANIFEST_DRAFT), dir.join("manifest.json"))?;
    sync_dir(dir)
}

/// The report of a session's end, as `report.json` beside its manifest:
/// what the session page (`thera report`) reads for the devices' summaries,
/// which the events and telemetry do not hold. Written atomically (a
/// temporary file renamed over it) and forced to disk; a recording without
/// it (a session killed before its end) is one whose end was not recorded.
pub fn write_report(dir: &Path, value: &impl serde::Serialize) -> std::io::Result<()> {
    let tmp = dir.join("report.json.tmp");
    let mut f = File::create(&tmp)?;
    let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    f.write_all(text.as_bytes())?;
    f.write_all(b"\n")?;
    f.sync_all()?;
    std::fs::rename(&tmp, dir.join("report.json"))?;
    sync_dir(dir)
}

fn write_draft(dir: &Path, value: &impl serde::Serialize, sync: bool) -> std::io::Result<()> {
    let mut f = File::create(dir.join(MANIFEST_DRAFT))?;
    let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    f.write_all(text.as_bytes())?;
    f.write_all(b"\n")?;
    if sync {
        f.sync_all()?;
    }
    Ok(())
}

fn sync_dir(dir: &Path) -> std::io::Result<()> {
    File::open(dir)?.sync_all()
}
