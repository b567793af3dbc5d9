//! The recorder thread: it receives row blocks and events from the control
//! loop, writes `telemetry.csv` (fixed decimals per channel) and
//! `events.jsonl`, flushes on time and at once after a safety event, syncs
//! the telemetry to disk as the session goes, and hands written blocks back
//! to their pool.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crossbeam::channel::{Receiver, Sender};

use crate::clock::Stopwatch;
use crate::event::Event;
use crate::rows::{RecordMsg, RowBlock};
use crate::spec::SessionDevices;

/// What the recorder wrote.
#[derive(Debug, Clone, Default)]
pub struct RecorderStats {
    /// Telemetry rows written.
    pub rows: u64,
    /// Events written.
    pub events: u64,
    /// Every event, in order, for the report.
    pub event_log: Vec<Event>,
}

/// Longest wall time between two flushes, s.
pub const FLUSH_EVERY_S: f64 = 0.5;
/// Telemetry written between two syncs to disk, bytes (about half a minute
/// of a knee session at 100 Hz; a dry-run writes it in milliseconds).
pub const SYNC_EVERY_BYTES: usize = 256 * 1024;

/// The recorder: runs on its own thread until `Finish` or the channel closes,
/// then forces its files to disk. Written row blocks go back through
/// `recycle` when given; every written event is copied to `tap` when given
/// (a full tap drops the copy).
pub fn run_recorder(
    dir: &Path,
    layout: SessionDevices,
    rx: Receiver<RecordMsg>,
    recycle: Option<Sender<Box<RowBlock>>>,
    tap: Option<Sender<Event>>,
) -> std::io::Result<RecorderStats> {
    let mut stats = RecorderStats::default();
    record(dir, layout, rx, recycle, tap, &mut stats)?.sync()?;
    Ok(stats)
}

/// The recording's data files, written and flushed to the end of the
/// session but not yet forced to disk.
#[derive(Debug)]
pub struct WrittenFiles {
    telemetry: File,
    events: File,
    syncer: TelemetrySyncer,
}

impl WrittenFiles {
    /// Force both files to disk; the two run side by side (the telemetry
    /// after any sync still under way).
    pub fn sync(self) -> std::io::Result<()> {
        let WrittenFiles {
            telemetry,
            events,
            syncer,
        } = self;
        std::thread::scope(|scope| {
            let ev = scope.spawn(move || events.sync_all());
            let tel = syncer.finish().and_then(|()| telemetry.sync_all());
            let ev = ev
                .join()
                .unwrap_or_else(|_| Err(std::io::Error::other("the events sync panicked")));
            tel.and(ev)
        })
    }
}

/// Syncs of the telemetry file to disk during the session, on a thread of
/// their own: a sync takes about a millisecond, and the recorder must not
/// wait for one — least of all at the end of a session, when the last rows
/// are still to be written. One request waits while a sync is under way;
/// more are merged into it.
#[derive(Debug)]
struct TelemetrySyncer {
    requests: Option<Sender<()>>,
    thread: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

impl TelemetrySyncer {
    fn start(file: &File) -> std::io::Result<TelemetrySyncer> {
        let file = file.try_clone()?;
        let (tx, rx) = crossbeam::channel::bounded::<()>(1);
        let thread = std::thread::Builder::new()
            .name("thera-sync".into())
            .spawn(move || {
                while rx.recv().is_ok() {
                    file.sync_data()?;
                }
                Ok(())
            })?;
        Ok(TelemetrySyncer {
            requests: Some(tx),
            thread: Some(thread),
        })
    }

    /// Ask for a sync of everything written so far (merged into one already
    /// waiting).
    fn request(&self) {
        if let Some(tx) = &self.requests {
            let _ = tx.try_send(());
        }
    }

    /// Wait for the syncs asked for; the first error of any of them.
    fn finish(mut self) -> std::io::Result<()> {
        self.requests = None;
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(std::io::Error::other("the telemetry sync thread panicked")),
            None => Ok(()),
        }
    }
}

impl Drop for TelemetrySyncer {
    /// A recorder that fails still lets its sync thread end.
    fn drop(&mut self) {
        self.requests = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The recorder's work up to the end of the session, as [`run_recorder`],
/// without the final sync to disk: returns the files. `stats` counts what
/// was written, also when a write fails (the error ends the recorder, and
/// the account says what the recording holds).
pub fn record(
    dir: &Path,
    layout: SessionDevices,
    rx: Receiver<RecordMsg>,
    recycle: Option<Sender<Box<RowBlock>>>,
    tap: Option<Sender<Event>>,
    stats: &mut RecorderStats,
) -> std::io::Result<WrittenFiles> {
    // The manifest written at the start (outcome "unfinished") reaches the
    // disk from here, off the session's critical path.
    if let Ok(m) = File::open(dir.join("manifest.json")) {
        m.sync_all()?;
    }
    let mut tel = BufWriter::with_capacity(1 << 16, File::create(dir.join("telemetry.csv"))?);
    let syncer = TelemetrySyncer::start(tel.get_ref())?;
    let mut ev = BufWriter::new(File::create(dir.join("events.jsonl"))?);
    writeln!(tel, "{}", layout.header())?;
    tel.flush()?;
    let decimals: Vec<u8> = layout
        .devices
        .iter()
        .flat_map(|(_, s)| (0..s.telemetry_len()).map(|i| s.telemetry_column(i).2))
        .collect();
    let mut since_flush = Stopwatch::start();
    let mut line: Vec<u8> = Vec::with_capacity(1 << 14);
    let mut dirty = false;
    // Telemetry bytes written since the last sync to disk.
    let mut unsynced = 0usize;
    loop {
        let msg = match rx.recv_timeout(std::time::Duration::from_secs_f64(FLUSH_EVERY_S / 2.0)) {
            Ok(m) => Some(m),
            Err(crossbeam::channel::RecvTimeoutError::Timeout) => None,
            Err(crossbeam::channel::RecvTimeoutError::Disconnected) => break,
        };
        let mut urgent = false;
        match msg {
            None => {}
            Some(RecordMsg::Rows(block)) => {
                line.clear();
                for (t, values) in block.rows() {
                    push_fixed(&mut line, t, 3);
                    for (v, d) in values.iter().zip(&decimals) {
                        line.push(b',');
                        push_fixed(&mut line, *v, *d);
                    }
                    line.push(b'\n');
                }
                tel.write_all(&line)?;
                unsynced += line.len();
                stats.rows += block.len() as u64;
                dirty = true;
                if let Some(r) = &recycle {
                    // A full pool (or a finished loop) simply drops the block.
                    let _ = r.try_send(block);
                }
            }
            Some(RecordMsg::Event(e)) => {
                let v = layout.event_json(&e);
                serde_json::to_writer(&mut ev, &v).map_err(std::io::Error::other)?;
                ev.write_all(b"\n")?;
                stats.events += 1;
                dirty = true;
                urgent = e.kind.is_urgent();
                if let Some(tap) = &tap {
                    let _ = tap.try_send(e.clone());
                }
                stats.event_log.push(e);
            }
            Some(RecordMsg::Finish) => break,
        }
        if dirty && (urgent || since_flush.elapsed_s() >= FLUSH_EVERY_S) {
            tel.flush()?;
            ev.flush()?;
            dirty = false;
            since_flush = Stopwatch::start();
        }
        if unsynced >= SYNC_EVERY_BYTES {
            // Onto the disk as the session goes, not all at its end: less to
            // lose to a power failure, and less to wait for when it finishes.
            tel.flush()?;
            syncer.request();
            unsynced = 0;
        }
    }
    let telemetry = tel.into_inner().map_err(|e| e.into_error())?;
    let events = ev.into_inner().map_err(|e| e.into_error())?;
    Ok(WrittenFiles {
        telemetry,
        events,
        syncer,
    })
}

/// "00" to "99": two digits at a time.
const DIGIT_PAIRS: &[u8; 200] = b"\
0001020304050607080910111213141516171819\
2021222324252627282930313233343536373839\
4041424344454647484950515253545556575859\
6061626364656667686970717273747576777879\
8081828384858687888990919293949596979899";

/// Append `v` with `decimals` fixed decimals (at most 6), rounded half away
/// from zero like [`f64::round`], quickly and deterministically: the digits
/// are written by hand, two at a time, because this runs for every
/// telemetry value. A value too large for that (or not finite) is written
/// as Rust formats it.
pub fn push_fixed(out: &mut Vec<u8>, v: f64, decimals: u8) {
    const P: [f64; 7] = [1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6];
    let d = decimals.min(6) as usize;
    let scaled = v * P[d];
    let a = scaled.abs();
    if a.is_nan() || a >= 9.0e15 {
        use std::io::Write as _;
        let _ = write!(out, "{v}");
        return;
    }
    // Below 2^53 the integer part and the remainder are exact, so this is
    // `scaled.round()` without the library call.
    let whole = a as u64;
    let n = whole + u64::from(a - whole as f64 >= 0.5);
    if scaled < 0.0 && n != 0 {
        out.push(b'-');
    }
    // Digits from the right, at least d + 1 of them.
    let mut buf = [b'0'; 24];
    let mut at = buf.len();
    let mut rest = n;
    while rest >= 100 {
        let pair = (rest % 100) as usize * 2;
        rest /= 100;
        at -= 2;
        buf[at..at + 2].copy_from_slice(&DIGIT_PAIRS[pair..pair + 2]);
    }
    if rest >= 10 {
        let pair = rest as usize * 2;
        at -= 2;
        buf[at..at + 2].copy_from_slice(&DIGIT_PAIRS[pair..pair + 2]);
    } else {
        at -= 1;
        buf[at] = b'0' + rest as u8;
    }
    // Leading zeros up to d + 1 digits (the buffer is zero-filled).
    at = at.min(buf.len() - (d + 1));
    let (int, frac) = buf[at..].split_at(buf.len() - at - d);
    out.extend_from_slice(int);
    if d > 0 {
        out.push(b'.');
        out.extend_from_slice(frac);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_formatting() {
        let mut s = Vec::new();
        for (v, d, want) in [
            (1.23456, 3, "1.235"),
            (-0.0004, 3, "0.000"),
            (-2.5, 1, "-2.5"),
            (12.0, 0, "12"),
            (0.05, 2, "0.05"),
            (-7.125, 4, "-7.1250"),
            (2.5, 0, "3"),
            (-2.5, 0, "-3"),
            (0.0, 0, "0"),
            (99.995, 2, "100.00"),
            (123456789.0, 6, "123456789.000000"),
            (f64::NAN, 2, "NaN"),
            (f64::NEG_INFINITY, 2, "-inf"),
        ] {
            s.clear();
            push_fixed(&mut s, v, d);
            assert_eq!(String::from_utf8_lossy(&s), want, "{v} with {d} decimals");
        }
    }

    /// The same digits as rounding with `f64::round` and formatting the integer.
    #[test]
    fn fixed_formatting_matches_round_then_format() {
        fn reference(v: f64, d: usize) -> String {
            let n = (v * 10f64.powi(d as i32)).round();
            let digits = format!("{:0w$}", n.abs() as u64, w = d + 1);
            let (int, frac) = digits.split_at(digits.len() - d);
            let sign = if n < 0.0 { "-" } else { "" };
            if d == 0 {
                format!("{sign}{int}")
            } else {
                format!("{sign}{int}.{frac}")
            }
        }
        let mut rng = crate::rng::Rng::new(7);
        let mut s = Vec::new();
        for k in 0..200_000 {
            let d = k % 7;
            let mag = 10f64.powi((k % 13) as i32 - 4);
            let mut v = rng.gauss() * mag;
            if k % 5 == 0 {
                // Exact halves of the last decimal.
                v = ((v * 10f64.powi(d as i32)).trunc() + 0.5) / 10f64.powi(d as i32);
            }
            s.clear();
            push_fixed(&mut s, v, d as u8);
            assert_eq!(
                String::from_utf8_lossy(&s),
                reference(v, d),
                "{v:e} with {d} decimals"
            );
        }
    }
}
