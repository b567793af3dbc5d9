//! A session's recording as the session holds it: the directory made and
//! the manifest written before anything moves, the recorder thread that
//! writes the telemetry and events the control loop sends, and the close —
//! the session's end recorded, the files forced to disk, the final manifest
//! put in force only once they are there, and whatever fails on the way
//! made the outcome.

use std::path::PathBuf;
use std::thread::JoinHandle;

use crossbeam::channel::{bounded, Receiver, Sender};

use super::manifest::{Manifest, RecordedOutcome, Stats};
use super::ControlOutput;
use crate::clock::ClockKind;
use crate::error::SessionError;
use crate::event::{Event, EventKind};
use crate::outcome::Outcome;
use crate::prepare::SessionOptions;
use crate::record::{self, RecorderStats};
use crate::rows::{RecordMsg, RowPool, BLOCK_S, VIRTUAL_BLOCK_S};
use crate::script::ProtocolParam;
use crate::spec::SessionDevices;
use crate::supervisor::StopCause;

/// An open recording.
pub(super) struct Recording {
    /// The session directory.
    pub dir: PathBuf,
    /// Where it was made; removed at the end when `scratch`.
    root: PathBuf,
    /// Recorded to a scratch directory (a check: nothing kept).
    pub scratch: bool,
    manifest: Manifest,
    tx: Sender<RecordMsg>,
    recorder: Option<JoinHandle<std::io::Result<()>>>,
    /// What was written, as soon as it is written (before the final sync).
    written: Receiver<RecorderStats>,
    layout: SessionDevices,
}

/// Where the telemetry goes: the channel to the recorder and the pool of
/// row blocks the control loop fills.
pub(super) type TelemetryPath = (Sender<RecordMsg>, RowPool);

/// Messages to the recorder in flight at most in virtual time: with the
/// pool's blocks (at most [`MAX_BLOCK_BYTES`](crate::rows::MAX_BLOCK_BYTES)
/// each), what a dry-run holds of its telemetry stays within a few tens of
/// MB.
const VIRTUAL_IN_FLIGHT: usize = 16;

/// Scratch recordings made by this process so far (each gets its own root).
static SCRATCH: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

impl Recording {
    /// Make the session directory, write the manifest (outcome `unfinished`)
    /// and start the recorder thread; every `telemetry_every`-th control
    /// tick is recorded. `event_tap` receives a copy of every event written.
    pub(super) fn open(
        opts: &SessionOptions,
        stem: &str,
        stamp: &str,
        manifest: Manifest,
        layout: &SessionDevices,
        telemetry_every: u64,
        event_tap: Option<Sender<Event>>,
    ) -> Result<(Recording, TelemetryPath), SessionError> {
        let (root, scratch) = match &opts.out_root {
            Some(r) => (r.clone(), false),
            // One scratch root per session: sessions of one process (a
            // trial's) run side by side, and each removes its own.
            None => (
                std::env::temp_dir().join(format!(
                    "thera-check-{}-{}",
                    std::process::id(),
                    SCRATCH.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
                )),
                true,
            ),
        };
        let dir =
            record::create_session_dir(&root, stem, stamp).map_err(|source| SessionError::Io {
                what: format!("cannot create a session directory under {}", root.display()),
                source,
            })?;
        record::write_manifest(&dir, &manifest).map_err(|source| SessionError::Io {
            what: format!("cannot write {}", dir.join("manifest.json").display()),
            source,
        })?;

        let realtime = opts.clock == ClockKind::Realtime;
        // Virtual time: the loop waits for the writer once this many
        // messages are in flight, and blocks come back to the pool, so the
        // rows held in memory stay bounded however long the session and
        // however slow the disk.
        let (tx, rx) = bounded::<RecordMsg>(if realtime { 65_536 } else { VIRTUAL_IN_FLIGHT });
        // Real time: 16 s of telemetry in flight before rows are dropped.
        let pool = RowPool::new(
            layout.width(),
            RowPool::rows_within(
                opts.control_rate_hz / telemetry_every as f64,
                if realtime { BLOCK_S } else { VIRTUAL_BLOCK_S },
                layout.width(),
            ),
            if realtime { 64 } else { 8 },
        );
        let recycle = pool.recycler();
        let rec_dir = dir.clone();
        let rec_layout = layout.clone();
        // What was written comes back as soon as it is written; the thread then
        // forces the files to disk while the final manifest is drafted.
        let (written_tx, written) = bounded::<RecorderStats>(1);
        let recorder = std::thread::Builder::new()
            .name("thera-recorder".into())
            .spawn(move || {
                let mut stats = RecorderStats::default();
                let files = record::record(
                    &rec_dir,
                    rec_layout,
                    rx,
                    Some(recycle),
                    event_tap,
                    &mut stats,
                );
                let _ = written_tx.send(stats);
                // A scratch recording is removed at the end: forcing it
                // to disk first would only cost time.
                let files = files?;
                if scratch {
                    Ok(())
                } else {
                    files.sync()
                }
            })
            .map_err(|source| SessionError::Io {
                what: "cannot start the recorder thread".into(),
                source,
            })?;
        let recording = Recording {
            dir,
            root,
            scratch,
            manifest,
            tx: tx.clone(),
            recorder: Some(recorder),
            written,
            layout: layout.clone(),
        };
        Ok((recording, (tx, pool)))
    }

    /// Close the recording of a session that ended with `stop` (none
    /// latched: it completed), the script's end in `detail`: record the
    /// session's end, let the recorder finish, and put the final manifest
    /// in force. A recording that could not be completed is the outcome,
    /// with the recorder's own error. Returns the outcome and what was
    /// written.
    pub(super) fn close(
        &mut self,
        control: &ControlOutput,
        detail: &str,
        params: &[ProtocolParam],
    ) -> (Outcome, RecorderStats) {
        // A control thread that failed is the session's end, with its
        // panic, whatever stop had been latched before it.
        let (stop, detail) = match &control.failure {
            Some(why) => (StopCause::ControlLost, why.as_str()),
            None => (control.stop.unwrap_or(StopCause::Completed), detail),
        };
        let layout = &self.layout;
        let mut outcome = Outcome::of_session(stop, layout, detail, &control.summaries);
        let _ = self.tx.send(RecordMsg::Event(Event {
            t: control.t_end,
            kind: EventKind::SessionEnd {
                outcome: outcome.code.to_string(),
                detail: outcome.detail.clone(),
            },
        }));
        let _ = self.tx.send(RecordMsg::Finish);
        let dir = &self.dir;
        let recorder_error = |joined: std::thread::Result<std::io::Result<()>>| match joined {
            Ok(Err(source)) => format!("writing the recording in {}: {source}", dir.display()),
            Ok(Ok(())) => "the recorder ended without its account".to_string(),
            Err(_) => "the recorder thread panicked".to_string(),
        };
        let recorder = &mut self.recorder;
        let mut join_recorder = || recorder.take().map_or(Ok(Ok(())), |r| r.join());
        // The account of what was written comes first (also from a recorder
        // that failed, up to its failure), then whether it all reached the disk.
        let (stats, mut failed) = match self.written.recv() {
            Ok(stats) => (stats, None),
            Err(_) => (
                RecorderStats::default(),
                Some(recorder_error(join_recorder())),
            ),
        };
        let fail = |outcome: &mut Outcome, why: &str| {
            *outcome = Outcome::from_end(StopCause::RecorderLost, layout, why);
        };
        if let Some(why) = &failed {
            fail(&mut outcome, why);
        }

        let manifest = &mut self.manifest;
        manifest.outcome = RecordedOutcome::Closed(outcome.clone());
        manifest.parameters = Some(params.to_vec());
        manifest.stats = Some(Stats {
            session_s: control.t_end,
            ticks: control.ticks,
            telemetry_rows: stats.rows,
            events: stats.events,
            dropped_rows: control.dropped_rows,
            dropped_events: control.dropped_events,
            deadline_overruns: control.overruns,
            worst_lateness_s: control.worst_lateness_s,
            wakeup_lateness: control.lateness.clone(),
        });
        manifest.realtime = control.realtime.clone();
        manifest.finished_utc = Some(crate::clock::wall_clock_utc());
        if failed.is_none() {
            // The final manifest goes to disk while the recorder syncs its
            // files, and is put in force only once they are there.
            let draft = record::write_manifest_draft(dir, manifest);
            match join_recorder() {
                Ok(Ok(())) => {}
                other => {
                    let why = recorder_error(other);
                    fail(&mut outcome, &why);
                    failed = Some(why);
                    manifest.outcome = RecordedOutcome::Closed(outcome.clone());
                }
            }
            if failed.is_none() {
                if let Err(e) = draft.and_then(|()| record::commit_manifest(dir)) {
                    let why = format!("cannot write {}: {e}", dir.join("manifest.json").display());
                    fail(&mut outcome, &why);
                    failed = Some(why);
                    manifest.outcome = RecordedOutcome::Closed(outcome.clone());
                }
            }
        }
        if failed.is_some() {
            // Wherever it can still be written: the manifest says why the
            // recording ends where it does (a full disk may refuse this too,
            // which the outcome then says as well).
            if let Err(e) = record::write_manifest(dir, manifest) {
                outcome.detail = format!(
                    "{}; the manifest could not be updated either ({e})",
                    outcome.detail
                );
            }
        }
        (outcome, stats)
    }

    /// The recording directory to report (none for a scratch recording,
    /// which is removed now).
    pub(super) fn keep(self) -> Option<PathBuf> {
        if self.scratch {
            let _ = std::fs::remove_dir_all(&self.root);
            None
        } else {
            Some(self.dir)
        }
    }
}
