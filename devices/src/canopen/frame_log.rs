//! The frame log of a device on CANopen: every frame its master sends and
//! receives, from the bring-up on, as candump lines in the recording
//! (`<device>.candump.log`), stamped with session time so that a dry-run's
//! log is as deterministic as its telemetry. The control thread only hands
//! each frame to a bounded channel (no allocation, no I/O); a thread of the
//! log's own writes them. In virtual time the control thread waits for the
//! writer when the channel is full; in real time it never waits, and a
//! frame that found the channel full is counted, said at the end, and left
//! out.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam::channel::{bounded, Sender, TryRecvError, TrySendError};
use thera_canopen::candump::{LogWriter, Stamp};
use thera_canopen::frame::Frame;
use thera_canopen::transport::{Transport, TransportError};
use thera_engine::device::Activity;

use super::bus::{PlantBus, PlantBusSend};

/// Frames the channel holds: 13 s of the busiest device at 1 kHz.
const CAPACITY: usize = 1 << 16;
/// How often the writer takes what the channel holds.
const DRAIN_EVERY: Duration = Duration::from_millis(2);
/// Frames kept from the bring-up until the log starts (a bring-up takes a
/// few hundred).
const BRING_UP_MAX: usize = 1 << 14;

/// One frame for the log: when (µs of session time) and the frame.
#[derive(Debug, Clone, Copy)]
struct Entry {
    stamp_us: u64,
    frame: Frame,
}

/// The open log: its channel and writer thread.
struct Sink {
    tx: Sender<Entry>,
    wait: bool,
    lost: u64,
    writer: JoinHandle<std::io::Result<u64>>,
    path: String,
}

/// A plant's bus with its traffic logged.
pub struct LoggedBus {
    inner: Box<dyn PlantBusSend>,
    interface: String,
    now_us: u64,
    /// The bring-up's frames, until the log starts (none once cycling).
    early: Option<Vec<Entry>>,
    sink: Option<Sink>,
}

impl LoggedBus {
    /// `inner`, logged as interface `interface` (the rig's bus name).
    pub fn new(inner: Box<dyn PlantBusSend>, interface: &str) -> LoggedBus {
        let interface: String = interface
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        LoggedBus {
            inner,
            interface,
            now_us: 0,
            early: Some(Vec::new()),
            sink: None,
        }
    }

    /// Session time from now on, µs (called by each control cycle: a log
    /// not started by the first cycle keeps no bring-up frames).
    pub fn set_now(&mut self, now_us: u64) {
        self.now_us = now_us;
        if self.sink.is_none() {
            self.early = None;
        }
    }

    fn record(&mut self, frame: &Frame) {
        let e = Entry {
            stamp_us: self.now_us,
            frame: *frame,
        };
        match (&mut self.sink, &mut self.early) {
            (Some(s), _) => {
                if s.wait {
                    if s.tx.send(e).is_err() {
                        s.lost += 1;
                    }
                } else if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) =
                    s.tx.try_send(e)
                {
                    s.lost += 1;
                }
            }
            (None, Some(early)) if early.len() < BRING_UP_MAX => early.push(e),
            _ => {}
        }
    }

    /// Start the log at `path`: the bring-up's frames, then every frame.
    pub fn start(&mut self, path: &Path, wait: bool) -> std::io::Result<()> {
        let file = File::create(path)?;
        let (tx, rx) = bounded::<Entry>(CAPACITY);
        let interface = self.interface.clone();
        let writer = std::thread::Builder::new()
            .name("thera-frame-log".into())
            .spawn(move || -> std::io::Result<u64> {
                let mut log = LogWriter::new(BufWriter::new(file), &interface);
                // Drained every few milliseconds rather than woken for each
                // frame: the control thread then hands a frame over without
                // a system call.
                loop {
                    match rx.try_recv() {
                        Ok(e) => log.log(Stamp(e.stamp_us), &e.frame)?,
                        Err(TryRecvError::Empty) => std::thread::sleep(DRAIN_EVERY),
                        Err(TryRecvError::Disconnected) => break,
                    }
                }
                let n = log.frames();
                log.into_inner()?
                    .into_inner()
                    .map_err(|e| e.into_error())?
                    .sync_all()?;
                Ok(n)
            })?;
        let mut sink = Sink {
            tx,
            wait,
            lost: 0,
            writer,
            path: path.display().to_string(),
        };
        for e in self.early.take().unwrap_or_default() {
            if sink.tx.send(e).is_err() {
                sink.lost += 1;
            }
        }
        self.sink = Some(sink);
        Ok(())
    }

    /// Close the log: every frame handed over written and synced.
    pub fn finish(&mut self) {
        if let Some(s) = self.sink.take() {
            drop(s.tx);
            match s.writer.join() {
                Ok(Ok(_)) if s.lost == 0 => {}
                Ok(Ok(n)) => eprintln!(
                    "{}: {} frames logged; {} left out (the disk fell behind the bus)",
                    s.path, n, s.lost
                ),
                Ok(Err(e)) => eprintln!("{}: the frame log could not be written: {e}", s.path),
                Err(_) => eprintln!("{}: the frame log's writer panicked", s.path),
            }
        }
    }
}

impl Transport for LoggedBus {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        self.inner.send(frame)?;
        self.record(frame);
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, TransportError> {
        let f = self.inner.recv(timeout)?;
        if let Some(frame) = &f {
            self.record(frame);
        }
        Ok(f)
    }
}

impl PlantBus for LoggedBus {
    fn set_activity(&mut self, activity: Activity) {
        self.inner.set_activity(activity)
    }
    fn is_simulated(&self) -> bool {
        self.inner.is_simulated()
    }
}

impl Drop for LoggedBus {
    fn drop(&mut self) {
        self.finish();
    }
}
