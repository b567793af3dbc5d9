//! The control loop: steps every device of a session one tick at a time, with
//! the supervisor between controller and actuator (contracts 2 and 4).
//!
//! Requests from the script (or the monitor) arrive as [`Command`]s through a
//! lock-free channel and are applied at the start of a tick; state leaves as
//! a copied [`Snapshot`]. Nothing here allocates, locks or does I/O per tick
//! in real time: telemetry rows are gathered in pre-allocated blocks and
//! events travel inline, both to the recorder thread.
//!
//! | part | what it holds |
//! |------|---------------|
//! | this module | [`Command`] and the [`ControlLoop`]: the tick, the stop, the hand-over to the recorder |
//! | `slot` | [`Slot`]: one device in the loop |
//! | `park` | [`ParkState`]: the lowering of a device to its rest before its plant lets it go |
//! | `state` | [`Snapshot`] and [`DeviceEnd`]: the loop's state as seen from outside |

use crossbeam::channel::{Receiver, Sender, TrySendError};

use crate::capacity::MAX_NOTICES;
use crate::clock::Stopwatch;
use crate::device::Activity;
use crate::event::{
    Event, EventKind, LimitRequest, ModeChange, Origin, ParamChange, PrimitiveStart,
};
use crate::rows::{RecordMsg, RowBlock, RowPool, BLOCK_S};
use crate::supervisor::{ClampOutcome, Fault, StopCause, StopProgress};

mod park;
mod slot;
mod state;

pub use park::{ParkProgress, ParkState};

pub use slot::Slot;
pub use state::{DeviceEnd, DeviceSnapshot, Snapshot};

/// A request to the control loop.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Set a device parameter (already range-checked).
    SetParam(ParamChange),
    /// Switch a device's mode (already validated).
    SetMode(ModeChange),
    /// Narrow an envelope limit.
    Limit(LimitRequest),
    /// Start a motion primitive (arguments validated and clamped).
    Primitive(PrimitiveStart),
    /// Tell the simulated patient what they are doing.
    Activity(Activity),
    /// Record a script event, stamped with the session time it arrives.
    Event(EventKind),
    /// Pause (true) or resume (false): devices hold, script time stands still.
    Pause(bool),
    /// Start the protective stop of every device.
    Stop(StopCause),
}

/// Counters kept by the loop.
#[derive(Debug, Clone, Copy, Default)]
pub struct LoopStats {
    /// Telemetry rows that could not be handed to the recorder (real time only).
    pub dropped_rows: u64,
    /// Events that could not be handed to the recorder (real time only).
    pub dropped_events: u64,
}

/// The control loop of a session.
pub struct ControlLoop {
    slots: Vec<Slot>,
    tick: u64,
    dt: f64,
    sink: Sender<RecordMsg>,
    pool: RowPool,
    block: Option<Box<RowBlock>>,
    blocking_sink: bool,
    telemetry_every: u64,
    /// Ticks left until the next telemetry row (0: this tick).
    row_countdown: u64,
    /// Rows covering [`BLOCK_S`] of session time, and the wall time since the
    /// last block went to the recorder: in virtual time a block is handed
    /// over early once both exceed [`BLOCK_S`], so a slow simulation still
    /// reaches the disk within the flush period.
    handover_rows: usize,
    since_handover: Stopwatch,
    /// Rows in the current block at which the wall clock is next read.
    next_wall_check: usize,
    stop: Option<StopCause>,
    applied_seq: u64,
    max_duration_s: f64,
    stats: LoopStats,
    paused: bool,
    paused_ticks: u64,
    /// This loop's identity, and the generation of its devices' parameters
    /// and envelopes (one more at each change), so that a snapshot refilled
    /// from the same loop copies them only when they changed.
    id: u64,
    settings_gen: u64,
    /// The recorder has gone (it could not write: a full disk, a file size
    /// limit, an I/O error): the next tick stops the session.
    recorder_gone: bool,
    /// In real time, something could not be handed to the recorder.
    recorder_behind: bool,
    /// The control thread's wake-up lateness over the ticks of the stale
    /// bound ([`stale_ticks`](crate::supervisor::stale_ticks), the first
    /// `stale_ticks` entries), ns, and how many were noted (real time; none
    /// in virtual time).
    wake_late_ns: [u64; crate::supervisor::MAX_STALE_TICKS],
    stale_ticks: usize,
    wake_late_noted: u64,
}

/// Identities of control loops (see [`ControlLoop::snapshot_into`]); 0 is
/// no loop's.
static NEXT_LOOP_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

impl ControlLoop {
    /// A loop over `slots` at `rate_hz`, writing a telemetry row every
    /// `telemetry_every` ticks into blocks from `pool`. With `blocking_sink`
    /// (virtual time) the loop waits for the recorder, and makes a new block
    /// when none is free, rather than drop anything; in real time it never
    /// waits nor allocates, and counts what it could not hand over.
    pub fn new(
        mut slots: Vec<Slot>,
        rate_hz: f64,
        telemetry_every: u64,
        (sink, pool): (Sender<RecordMsg>, RowPool),
        blocking_sink: bool,
        max_duration_s: f64,
    ) -> ControlLoop {
        let handover_rows = RowPool::rows_for(rate_hz / telemetry_every.max(1) as f64, BLOCK_S);
        for s in &mut slots {
            s.sup.set_period(1.0 / rate_hz);
        }
        ControlLoop {
            slots,
            tick: 0,
            dt: 1.0 / rate_hz,
            sink,
            pool,
            block: None,
            blocking_sink,
            telemetry_every: telemetry_every.max(1),
            row_countdown: 0,
            handover_rows,
            since_handover: Stopwatch::start(),
            next_wall_check: handover_rows,
            stop: None,
            applied_seq: 0,
            max_duration_s,
            stats: LoopStats::default(),
            paused: false,
            paused_ticks: 0,
            id: NEXT_LOOP_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            settings_gen: 0,
            recorder_gone: false,
            recorder_behind: false,
            wake_late_ns: [0; crate::supervisor::MAX_STALE_TICKS],
            stale_ticks: crate::supervisor::stale_ticks(1.0 / rate_hz) as usize,
            wake_late_noted: 0,
        }
    }

    /// Session time, s (always `tick × period`). The tick count goes
    /// through `i64` because the signed conversion is one instruction on
    /// x86-64 and the unsigned one is several (it stays below 2⁶³).
    pub fn t(&self) -> f64 {
        self.tick as i64 as f64 * self.dt
    }

    /// Control period, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The devices.
    pub fn slots(&self) -> &[Slot] {
        &self.slots
    }

    /// The session's stop cause, once stopping.
    pub fn stop_cause(&self) -> Option<StopCause> {
        self.stop
    }

    /// Counters.
    pub fn stats(&self) -> LoopStats {
        self.stats
    }

    /// The stop is over: every device has reached its safe state, or
    /// `max_s` seconds have passed since the stop began without it (false
    /// while running).
    ///
    /// A park under way (a device being lowered to its rest before its
    /// plant lets it go) holds the end off until it is at rest or its own
    /// bound has passed.
    pub fn stop_over(&self, max_s: f64) -> bool {
        // Every device latches in the same `latch_all`: its time is the stop's.
        let t0 = self
            .slots
            .iter()
            .filter_map(|s| s.sup.stop_state().map(|st| st.t0))
            .fold(f64::INFINITY, f64::min);
        if self.slots.iter().any(|s| s.park.lowering()) {
            return false;
        }
        self.stop.is_some() && (self.all_safe() || self.t() - t0 >= max_s)
    }

    /// Every device has reached its safe state (false while running).
    pub fn all_safe(&self) -> bool {
        self.stop.is_some()
            && self.slots.iter().all(|s| {
                s.sup
                    .stop_state()
                    .is_some_and(|st| st.reached_after.is_some())
            })
    }

    /// Hand a message to the recorder. The recorder ends before the
    /// session only when it cannot write; that is noted here and the next
    /// tick stops the session ([`StopCause::RecorderLost`]). In real time
    /// the loop never waits: a message that finds the channel full is
    /// counted, and the next tick stops the session
    /// ([`StopCause::RecorderBehind`]) — nothing goes on unrecorded.
    fn send(&mut self, msg: RecordMsg) {
        if self.blocking_sink {
            if self.sink.send(msg).is_err() {
                self.recorder_gone = true;
            }
            return;
        }
        match self.sink.try_send(msg) {
            Ok(()) => {}
            Err(TrySendError::Full(m)) => {
                self.recorder_behind = true;
                match m {
                    RecordMsg::Rows(b) => {
                        self.stats.dropped_rows += b.len() as u64;
                        // Back to the pool rather than freed on the control thread.
                        let _ = self.pool.recycler().try_send(b);
                    }
                    _ => self.stats.dropped_events += 1,
                }
            }
            Err(TrySendError::Disconnected(_)) => self.recorder_gone = true,
        }
    }

    /// At the session's end, with every device at rest: each plant leaves
    /// its actuators in their end state, and what it measured is recorded.
    pub fn finish_plants(&mut self) {
        for i in 0..self.slots.len() {
            if let Some(end) = self.slots[i].plant.finish() {
                self.emit(EventKind::PlantEnd {
                    device: i,
                    reached: end.reached,
                    what: end.what.clone(),
                });
                self.slots[i].plant_end = Some(end);
            }
        }
    }

    /// Record an event now. Before an urgent event (safety, stop, end) the
    /// rows held so far go to the recorder, which flushes after the event.
    pub fn emit(&mut self, kind: EventKind) {
        if kind.is_urgent() {
            self.flush_rows();
        }
        let t = self.t();
        self.send(RecordMsg::Event(Event { t, kind }));
    }

    /// Hand the telemetry rows held so far to the recorder.
    pub fn flush_rows(&mut self) {
        if let Some(b) = self.block.take() {
            if b.is_empty() {
                self.block = Some(b);
            } else {
                self.send(RecordMsg::Rows(b));
                self.next_wall_check = self.handover_rows;
                if self.blocking_sink {
                    self.since_handover = Stopwatch::start();
                }
            }
        }
    }

    /// Append this tick's telemetry row.
    fn record_row(&mut self, t: f64) {
        if self.block.is_none() {
            self.block = self.pool.take(self.blocking_sink);
        }
        let slots = &self.slots;
        let Some(b) = self.block.as_mut() else {
            // No free block in real time: the recorder has every one.
            self.stats.dropped_rows += 1;
            self.recorder_behind = true;
            return;
        };
        b.push(t, slots.iter().map(|s| &s.tel[..s.nc + s.na]));
        let mut due = b.is_full();
        if self.blocking_sink && !due && b.len() >= self.next_wall_check {
            // Every `handover_rows` rows: has the wall clock passed BLOCK_S?
            self.next_wall_check = b.len() + self.handover_rows;
            due = self.since_handover.elapsed_s() >= BLOCK_S;
        }
        if due {
            self.flush_rows();
        }
    }

    /// Note how late the control thread woke for the coming tick, ns (the
    /// real-time backend, after each wait).
    pub fn note_wake_lateness(&mut self, ns: u64) {
        let n = self.stale_ticks as u64;
        self.wake_late_ns[(self.wake_late_noted % n) as usize] = ns;
        self.wake_late_noted += 1;
    }

    /// The latest wake-up over the last ticks noted, µs (none if none was).
    fn wake_late_max_us(&self) -> Option<f64> {
        let n = (self.wake_late_noted as usize).min(self.stale_ticks);
        (n > 0).then(|| self.wake_late_ns[..n].iter().copied().max().unwrap_or(0) as f64 / 1000.0)
    }

    /// Start the protective stop of every device (SAFE-013); the first cause wins.
    pub fn latch_all(&mut self, cause: StopCause) {
        let t = self.t();
        if self.stop.is_none() {
            self.stop = Some(cause);
        }
        for i in 0..self.slots.len() {
            if self.slots[i].sup.latch(cause, t) {
                self.emit(EventKind::StopBegin { device: i, cause });
            }
        }
    }

    /// Apply one request (at the start of the next tick in real time, at once in virtual time).
    pub fn apply(&mut self, seq: u64, cmd: Command) {
        self.applied_seq = self.applied_seq.max(seq);
        let stopped = self.stop.is_some();
        match cmd {
            Command::Event(kind) => self.emit(kind),
            Command::Stop(cause) => self.latch_all(cause),
            Command::Pause(p) => {
                if p != self.paused && !(p && stopped) {
                    self.paused = p;
                    for s in &mut self.slots {
                        s.ctl.set_paused(p);
                    }
                    self.emit(EventKind::Pause {
                        paused: p,
                        by: Origin::Operator,
                    });
                }
            }
            Command::Activity(a) => {
                for s in &mut self.slots {
                    s.plant.set_activity(a);
                }
                self.emit(EventKind::Activity { name: a.name() });
            }
            _ if stopped => {
                let (device, what) = match cmd {
                    Command::SetParam(c) => (c.device, "parameter change"),
                    Command::SetMode(c) => (c.device, "mode change"),
                    Command::Limit(r) => (r.device, "limit change"),
                    Command::Primitive(p) => (p.device, "motion primitive"),
                    _ => (0, "request"),
                };
                self.emit(EventKind::IgnoredAfterStop { device, what });
            }
            Command::SetParam(change) => {
                let s = &mut self.slots[change.device];
                let old = s.params[change.param];
                s.params[change.param] = change.value;
                self.settings_gen += 1;
                self.emit(EventKind::Param { change, old });
            }
            Command::SetMode(change) => {
                let s = &mut self.slots[change.device];
                s.mode = change.mode;
                let tel = s.tel;
                s.ctl.set_mode(change.mode, &tel);
                self.emit(EventKind::Mode(change));
            }
            Command::Limit(request) => {
                let s = &mut self.slots[request.device];
                let (min, max) = request.requested;
                if let Ok(applied) = s.sup.narrow(request.limit, min, max) {
                    self.settings_gen += 1;
                    self.emit(EventKind::Limit { request, applied });
                }
            }
            Command::Primitive(start) => {
                let s = &mut self.slots[start.device];
                let tel = s.tel;
                s.ctl.start_primitive(start.primitive, start.args(), &tel);
                self.emit(EventKind::Primitive(start));
            }
        }
    }

    /// Drain every pending request from `rx` (real time).
    pub fn apply_pending(&mut self, rx: &Receiver<(u64, Command)>) -> bool {
        loop {
            match rx.try_recv() {
                Ok((seq, cmd)) => self.apply(seq, cmd),
                Err(crossbeam::channel::TryRecvError::Empty) => return true,
                Err(crossbeam::channel::TryRecvError::Disconnected) => return false,
            }
        }
    }

    /// Run one control tick.
    pub fn tick(&mut self) {
        let t = self.t();
        if self.stop.is_none() && t >= self.max_duration_s {
            self.latch_all(StopCause::SessionTimeLimit);
        }
        // Nothing runs unrecorded: a recorder that could not write stops the
        // session at once (what it could not write is lost, the motion is not
        // continued without a record).
        if self.recorder_gone && self.stop.is_none() {
            self.latch_all(StopCause::RecorderLost);
        }
        if self.recorder_behind && self.stop.is_none() {
            self.latch_all(StopCause::RecorderBehind);
        }
        // Pass 1: read every sensor and check it, so that a fault on any device
        // stops all of them before any command of this tick is computed. The
        // first fault stops every device; later ones are then ignored.
        for i in 0..self.slots.len() {
            let s = &mut self.slots[i];
            let status = s.plant.sense(&mut s.sensors[..s.n_sensors]);
            if let Some(mut f) = s.sup.check_sensors(&s.sensors[..s.n_sensors], status) {
                if s.sup.stop_state().is_none() {
                    // A stale sample says how late the loop itself woke
                    // meanwhile, so the host's timing can be told from the
                    // sensor's.
                    if let Fault::StaleSensor {
                        wake_late_max_us, ..
                    } = &mut f
                    {
                        *wake_late_max_us = self.wake_late_max_us();
                    }
                    self.device_fault(i, f);
                }
            }
        }
        // Pass 2: compute, supervise and apply each device's command.
        for i in 0..self.slots.len() {
            self.control_device(i, t);
        }
        // A row every `telemetry_every` ticks, from tick 0.
        if self.row_countdown == 0 {
            self.record_row(t);
            self.row_countdown = self.telemetry_every;
        }
        self.row_countdown -= 1;
        if self.paused {
            self.paused_ticks += 1;
        }
        self.tick += 1;
    }

    /// One device's tick after its sensors were read: controller, telemetry
    /// check, clamp and actuation. Everything that records an event, and the
    /// whole tick of a device that is stopping, is out of line, so the
    /// common tick stays short.
    fn control_device(&mut self, i: usize, t: f64) {
        let dt = self.dt;
        let s = &mut self.slots[i];
        if s.sup.stop_state().is_some() {
            return self.stopping_device(i, t);
        }
        let (ctl, mut io) = s.tick_io(t, dt);
        ctl.update(&mut io);
        if let Some(f) = s.sup.check_telemetry(&s.tel[..s.nc]) {
            self.device_fault(i, f);
            // The stop starts in this very tick: the command is recomputed.
            return self.stopping_device(i, t);
        }
        if !s.notices.is_empty() {
            self.emit_notices(i);
        }
        self.clamp_and_actuate(i);
    }

    /// The tick of a device whose protective stop is latched: the stop's
    /// command, clamp and actuation, then the stop's bookkeeping from the
    /// measured state and the command applied (SAFE-010).
    ///
    /// Once the safe state is reached, a device whose plant asks for it
    /// is parked (lowered to its rest) instead: the park's command, and its
    /// rest decided from the measured state.
    #[cold]
    fn stopping_device(&mut self, i: usize, t: f64) {
        let dt = self.dt;
        let s = &mut self.slots[i];
        if s.park.state != ParkState::None {
            return self.parking_device(i, t);
        }
        let since = s.sup.stop_state().map_or(0.0, |st| t - st.t0);
        let (ctl, mut io) = s.tick_io(t, dt);
        ctl.protective_stop(&mut io, since);
        if !self.slots[i].notices.is_empty() {
            self.emit_notices(i);
        }
        self.clamp_and_actuate(i);
        let s = &mut self.slots[i];
        match s.sup.stop_progress(t, &s.tel[..s.nc + s.na]) {
            StopProgress::NotStopped
            | StopProgress::Stopping
            | StopProgress::Safe
            | StopProgress::BoundExceeded => {}
            progress => self.stop_progress_event(i, progress),
        }
    }

    /// The tick of a device being parked (or parked): the park's command,
    /// clamp and actuation, then its rest from the measured state.
    #[cold]
    fn parking_device(&mut self, i: usize, t: f64) {
        let dt = self.dt;
        let s = &mut self.slots[i];
        let since = s.park.since(t);
        let (ctl, mut io) = s.tick_io(t, dt);
        ctl.park(&mut io, since);
        if !self.slots[i].notices.is_empty() {
            self.emit_notices(i);
        }
        self.clamp_and_actuate(i);
        let s = &mut self.slots[i];
        let bound_s = s.park.bound_s();
        match s.park.progress(t, dt, &s.tel[..s.nc + s.na]) {
            ParkProgress::Lowering => {}
            ParkProgress::AtRestNow(after_s) => self.emit(EventKind::ParkEnd {
                device: i,
                at_rest: true,
                after_s,
                bound_s,
            }),
            ParkProgress::NotAtRestNow => self.emit(EventKind::ParkEnd {
                device: i,
                at_rest: false,
                after_s: bound_s,
                bound_s,
            }),
        }
    }

    /// Clamp the commands in place in their telemetry columns (SAFE-001,
    /// SAFE-008), so that what is recorded is what is applied, and actuate.
    #[inline]
    fn clamp_and_actuate(&mut self, i: usize) {
        let dt = self.dt;
        let s = &mut self.slots[i];
        let (nc, na) = (s.nc, s.na);
        let command = &mut s.tel[nc..nc + na];
        let outcome = s.sup.clamp(command, &mut s.clamps);
        s.plant.actuate(command, dt);
        if let ClampOutcome::Record(nf) = outcome {
            self.clamp_events(i, nf);
        }
    }

    /// A fault found by the supervisor on device `i`: recorded, every device stopped.
    #[cold]
    fn device_fault(&mut self, i: usize, f: Fault) {
        self.emit(EventKind::Safety {
            device: i,
            fault: f,
        });
        self.latch_all(StopCause::Fault {
            device: i,
            fault: f,
        });
    }

    /// Record the notices device `i`'s controller raised this tick.
    #[cold]
    fn emit_notices(&mut self, i: usize) {
        let mut out = [None; MAX_NOTICES];
        for (k, n) in self.slots[i].notices.drain().enumerate() {
            out[k] = Some(n);
        }
        for n in out.into_iter().flatten() {
            self.emit(EventKind::Notice {
                device: i,
                notice: n,
            });
        }
    }

    /// Record the safe state reached, or its bound exceeded (then the
    /// device's commands are held to their safe-state limits from the next
    /// tick on).
    #[cold]
    fn stop_progress_event(&mut self, i: usize, progress: StopProgress) {
        let stop = self.slots[i].spec.stop;
        match progress {
            StopProgress::ReachedNow(after_s) => {
                self.emit(EventKind::StopReached {
                    device: i,
                    after_s,
                    bound_s: stop.bound_s,
                    settle_s: stop.settle_s,
                });
                // At its safe state within the bound: lowered to its rest
                // from the next tick on, where the plant would let it go
                // with nothing holding it.
                let t = self.t();
                let s = &mut self.slots[i];
                if let (Some(why), true, false) = (
                    s.plant.park_before_end(),
                    s.park.exists(),
                    s.sup.stop_state().is_some_and(|st| st.bound_exceeded),
                ) {
                    s.park.begin(t);
                    self.emit(EventKind::ParkBegin { device: i, why });
                }
            }
            StopProgress::BoundExceededNow => {
                self.emit(EventKind::Safety {
                    device: i,
                    fault: Fault::StopBoundExceeded {
                        bound_s: stop.bound_s,
                    },
                });
                self.slots[i].sup.hold_to_rest_limits();
                self.settings_gen += 1;
            }
            _ => {}
        }
    }

    /// Record the clamps that began this tick on device `i`, and a
    /// non-finite command `nf`, which starts the stop unless one is under way
    /// (once stopped, a non-finite command is already replaced by zero every
    /// tick).
    #[cold]
    fn clamp_events(&mut self, i: usize, nf: Option<Fault>) {
        for k in 0..self.slots[i].na {
            let Some(c) = self.slots[i].clamps[k].take() else {
                continue;
            };
            self.emit(EventKind::CommandClamp {
                device: i,
                actuator: c.actuator,
                requested: c.requested,
                applied: c.applied,
            });
        }
        if let Some(f) = nf {
            if self.slots[i].sup.stop_state().is_none() {
                self.device_fault(i, f);
            }
        }
    }

    /// Run ticks until session time reaches `t_end` (virtual time).
    pub fn run_until(&mut self, t_end: f64) {
        while self.t() + 0.5 * self.dt < t_end {
            self.tick();
        }
    }

    /// Copy the session's state into `out` (only this session's devices).
    /// Parameters and envelopes change seldom: when `out` was last filled
    /// from this loop and they have not changed since, they are not copied
    /// again (the script rate refills one snapshot a hundred times a second).
    /// So a snapshot whose parameters or envelopes were edited by hand is
    /// refilled from [`ControlLoop::snapshot`], not through this.
    pub fn snapshot_into(&self, out: &mut Snapshot) {
        let settings = (self.id, self.settings_gen);
        let stale = out.settings_of != settings;
        for (d, s) in out.devices.iter_mut().zip(&self.slots) {
            // Only the columns the device has: those past them are never read.
            let n = s.nc + s.na;
            d.telemetry[..n].copy_from_slice(&s.tel[..n]);
            if stale {
                d.params = s.params;
                d.envelope = s.sup.envelope;
            }
            d.mode = s.mode;
            d.busy = s.ctl.busy();
            d.stop = s.sup.stop_state().copied();
            d.simulated = s.plant.is_simulated();
        }
        out.settings_of = settings;
        out.t = self.t();
        out.script_t = (self.tick - self.paused_ticks) as i64 as f64 * self.dt;
        out.paused = self.paused;
        out.tick = self.tick;
        out.applied_seq = self.applied_seq;
        out.stop = self.stop;
        out.all_safe = self.all_safe();
        out.parking = self.slots.iter().any(|s| s.park.lowering());
        out.n = self.slots.len();
    }

    /// The session's state.
    pub fn snapshot(&self) -> Snapshot {
        let mut out = Snapshot::idle();
        if let Some(first) = self.slots.first() {
            for d in &mut out.devices {
                d.envelope = first.sup.envelope;
            }
        }
        self.snapshot_into(&mut out);
        out
    }
}

impl Drop for ControlLoop {
    /// Rows still held go to the recorder, however the loop ends.
    fn drop(&mut self) {
        self.flush_rows();
    }
}
