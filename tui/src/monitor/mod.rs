//! The live session monitor of `thera run`, and the replay of a recording
//! in the same views (`thera replay`): ratatui on crossterm.
//!
//! | file | what it holds |
//! |------|---------------|
//! | `app.rs` | the model fed by the runtime (or a replay), and keys mapped to actions |
//! | `view.rs` | pure render functions |
//! | `replay.rs` | a recording played back into the model: speed, seeking by time, phase and event |
//! | `mod.rs` | the terminal: set up, frame loops, always restored |
//!
//! The monitor never sits on the control path: it reads the newest snapshot
//! from a latest-value hand-off the control loop overwrites without waiting,
//! and the recorder's copies of events from a channel that drops rather than
//! blocks. Stop (Space/Esc/Ctrl-C) sets the session's stop flag, which the
//! control loop reads at the start of every tick: the protective stop begins
//! within one control period. If the monitor fails or panics, the terminal is
//! restored and the session stopped.

pub mod app;
pub mod replay;
pub mod view;

use std::time::Duration;

use anyhow::{Context, Result};
use crossbeam::channel::Receiver;
use ratatui::crossterm::event::{self, Event as TermEvent};
use thera_engine::control::{Command, Snapshot};
use thera_engine::event::{Event, Origin, ParamChange};
use thera_engine::session::{SessionControls, EXTERNAL_MONITOR_LOST, EXTERNAL_OPERATOR};

use app::{action_for, App, Effect};

/// Frame period: 25 frames per second.
pub const FRAME: Duration = Duration::from_millis(40);

/// What the monitor reads.
pub struct Feeds {
    /// Newest snapshots.
    pub snapshots: Receiver<Snapshot>,
    /// Recorded events.
    pub events: Receiver<Event>,
    /// The session's outcome line, once it has ended.
    pub ended: Receiver<String>,
}

/// Carry out an effect of a key on the session.
fn apply(controls: &SessionControls, effect: Effect) {
    match effect {
        Effect::Stop => controls.request_stop(EXTERNAL_OPERATOR),
        Effect::Pause(p) => {
            controls.operator(Command::Pause(p));
        }
        Effect::SetParam {
            device,
            param,
            value,
        } => {
            controls.operator(Command::SetParam(ParamChange {
                device,
                param,
                value,
                by: Origin::Operator,
            }));
        }
        Effect::None | Effect::Quit => {}
    }
}

/// Take everything the runtime has reported since the last frame.
fn drain(app: &mut App, feeds: &Feeds) {
    while let Ok(s) = feeds.snapshots.try_recv() {
        app.on_snapshot(s);
    }
    while let Ok(e) = feeds.events.try_recv() {
        app.on_event(&e);
    }
    if let Ok(o) = feeds.ended.try_recv() {
        app.on_end(o);
    }
}

/// The monitor's terminal hung up or closed.
#[derive(Debug)]
struct TerminalGone;

impl std::fmt::Display for TerminalGone {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the terminal is gone (hung up or closed)")
    }
}

impl std::error::Error for TerminalGone {}

/// Wait up to `timeout` for a key on stdin: true when one is there. A
/// terminal that has gone (hung up, closed) is an error — the monitor then
/// stops the session and leaves — rather than a stream of end-of-files,
/// which the terminal library would read in a loop without end.
fn keyboard_ready(timeout: Duration) -> Result<bool> {
    let mut fd = libc::pollfd {
        fd: libc::STDIN_FILENO,
        events: libc::POLLIN,
        revents: 0,
    };
    let ms = libc::c_int::try_from(timeout.as_millis()).unwrap_or(libc::c_int::MAX);
    // SAFETY-justified FFI: poll(2) on one pollfd that lives on this stack
    // for the call; no memory is shared.
    #[allow(unsafe_code)]
    let n = unsafe { libc::poll(&mut fd, 1, ms) };
    if n < 0 {
        let e = std::io::Error::last_os_error();
        if e.kind() == std::io::ErrorKind::Interrupted {
            return Ok(false);
        }
        return Err(e).context("cannot wait for the keyboard");
    }
    if fd.revents & (libc::POLLHUP | libc::POLLERR | libc::POLLNVAL) != 0 {
        return Err(TerminalGone.into());
    }
    Ok(n > 0 && fd.revents & libc::POLLIN != 0)
}

/// Install the panic hook of the monitor's thread (the calling one): a
/// panic there stops the session as the monitor lost (a lost thread, exit
/// 8: not an operator's stop), then ratatui's hook restores the terminal
/// and the panic is told. A panic on another thread leaves the screen to
/// the monitor (restoring the terminal there would take the stop key's raw
/// mode from the operator mid-session): that thread's own end is recorded
/// by the session (the control thread's in the manifest, the script's and
/// the recorder's as their outcomes).
fn stop_on_monitor_panic(controls: &SessionControls) {
    let previous = std::panic::take_hook();
    let c = controls.clone();
    let monitor = std::thread::current().id();
    std::panic::set_hook(Box::new(move |info| {
        if std::thread::current().id() == monitor {
            c.request_stop(EXTERNAL_MONITOR_LOST);
            previous(info);
        }
    }));
}

/// Run the monitor until the operator quits a stopped session (or a signal
/// has ended it). The terminal is restored on every way out.
pub fn run(mut app: App, controls: &SessionControls, feeds: &Feeds) -> Result<()> {
    let mut terminal = ratatui::try_init().context("cannot set up the terminal")?;
    stop_on_monitor_panic(controls);
    let result = (|| -> Result<()> {
        loop {
            drain(&mut app, feeds);
            terminal
                .draw(|f| view::render(f, &app))
                .context("cannot draw the monitor")?;
            // A signal stops the session; leave once it has ended.
            let signalled = controls.stop.load(std::sync::atomic::Ordering::SeqCst)
                && controls.cause.load(std::sync::atomic::Ordering::SeqCst) != EXTERNAL_OPERATOR;
            if signalled && app.ended.is_some() {
                return Ok(());
            }
            if !keyboard_ready(FRAME)? {
                continue;
            }
            // Every event the bytes that came hold (one read may bring
            // several keys; those the library keeps would wait for the next
            // byte otherwise).
            while event::poll(Duration::ZERO).context("cannot read the keyboard")? {
                if let TermEvent::Key(k) = event::read().context("cannot read the keyboard")? {
                    if let Some(a) = action_for(&k) {
                        let effect = app.handle(a);
                        if effect == Effect::Quit {
                            return Ok(());
                        }
                        apply(controls, effect);
                    }
                }
            }
        }
    })();
    match &result {
        // A hung-up terminal is what SIGHUP says, whichever of the two is
        // seen first: the same cause either way.
        Err(e) if e.is::<TerminalGone>() => controls.request_stop(libc::SIGHUP),
        // The monitor is gone: the session must not run on unwatched.
        Err(_) => controls.request_stop(EXTERNAL_MONITOR_LOST),
        Ok(()) => {}
    }
    restore(terminal);
    result
}

/// Give the terminal back. Without ratatui's messages: on a terminal that
/// has gone they would be written to a dead stderr, and a failed eprintln!
/// panics — which during a session would end the process before the
/// session records its stop.
fn restore(mut terminal: ratatui::DefaultTerminal) {
    if terminal.show_cursor().is_err() {
        // Its drop would try again and print the failure.
        std::mem::forget(terminal);
    }
    let _ = ratatui::try_restore();
}

/// Play a recording in the monitor's views until the operator quits (or
/// the terminal goes). The terminal is restored on every way out.
pub fn play(mut player: replay::Player) -> Result<()> {
    let mut terminal = ratatui::try_init().context("cannot set up the terminal")?;
    let result = (|| -> Result<()> {
        let watch = thera_engine::clock::Stopwatch::start();
        let mut last = watch.elapsed_s();
        loop {
            let now = watch.elapsed_s();
            player.advance(now - last);
            last = now;
            terminal
                .draw(|f| view::render(f, &player.app))
                .context("cannot draw the replay")?;
            if !keyboard_ready(FRAME)? {
                continue;
            }
            while event::poll(Duration::ZERO).context("cannot read the keyboard")? {
                if let TermEvent::Key(k) = event::read().context("cannot read the keyboard")? {
                    if let Some(a) = replay::action_for(&k) {
                        if player.handle(a) {
                            return Ok(());
                        }
                    }
                }
            }
        }
    })();
    restore(terminal);
    result
}

#[cfg(test)]
mod tests {
    use super::app::{Action, App, PlannedPhase, State};
    use super::view;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;
    use thera_devices::knee;
    use thera_engine::control::{ControlLoop, Slot};
    use thera_engine::envelope::Envelope;
    use thera_engine::event::{Event, EventKind, ModeChange};
    use thera_engine::patient::PatientProfile;
    use thera_engine::rows::RowPool;
    use thera_engine::spec::SessionDevices;
    use thera_engine::supervisor::StopCause;

    fn knee_app() -> (App, ControlLoop) {
        let layout = SessionDevices {
            devices: vec![("knee".into(), &knee::SPEC)],
        };
        let parts = knee::build_simulated(&PatientProfile::default_patient(), 1).unwrap();
        let (tx, _rx) = crossbeam::channel::unbounded();
        std::mem::forget(_rx);
        let slot = Slot::new(
            "knee".into(),
            parts.kind,
            parts.controller,
            parts.plant,
            Envelope::hardware(&knee::SPEC),
        );
        let mut c = ControlLoop::new(
            vec![slot],
            1000.0,
            10,
            (tx, RowPool::new(knee::SPEC.telemetry_len(), 25, 2)),
            true,
            100.0,
        );
        // Hold the seated leg with the spring (transparent would let it drop).
        c.apply(
            1,
            thera_engine::control::Command::SetMode(ModeChange {
                device: 0,
                mode: knee::mode::POSITION,
                by: thera_engine::event::Origin::Script,
            }),
        );
        let app = App::new(
            "knee_progressive_stretch.rhai".into(),
            "stiff knee".into(),
            true,
            layout,
            vec![
                PlannedPhase {
                    name: "approach".into(),
                    start_s: 0.0,
                    duration_s: 6.0,
                },
                PlannedPhase {
                    name: "stretch".into(),
                    start_s: 6.0,
                    duration_s: 100.0,
                },
            ],
            Some(106.0),
        );
        (app, c)
    }

    /// What a test terminal shows, line by line (the replay's tests too).
    pub(super) fn text(t: &Terminal<TestBackend>) -> String {
        let b = t.backend().buffer();
        let mut s = String::new();
        for y in 0..b.area.height {
            for x in 0..b.area.width {
                s.push_str(b[(x, y)].symbol());
            }
            s.push('\n');
        }
        s
    }

    #[test]
    fn renders_the_full_monitor_at_80x24() {
        let (mut app, mut c) = knee_app();
        for _ in 0..50 {
            for _ in 0..10 {
                c.tick();
            }
            app.on_snapshot(c.snapshot());
        }
        app.on_event(&Event {
            t: 0.0,
            kind: EventKind::PhaseBegin {
                name: "approach".into(),
            },
        });
        let mut t = Terminal::new(TestBackend::new(80, 24)).unwrap();
        t.draw(|f| view::render(f, &app)).unwrap();
        let s = text(&t);
        assert!(s.contains("THERA"), "{s}");
        assert!(s.contains("SIMULATED"), "{s}");
        assert!(s.contains("RUNNING"), "{s}");
        assert!(s.contains("approach"), "{s}");
        assert!(s.contains("stiffness"), "live parameters listed:\n{s}");
        assert!(s.contains("angle"), "{s}");
        assert!(s.contains("phase approach begins"), "event log:\n{s}");
        assert!(s.contains("Space/Esc stop"), "{s}");
        assert!(s.contains("control loop  timing from its first"), "{s}");
    }

    /// The header's second line gives the real-time loop's p99.9 wake-up
    /// lateness and its overruns as the snapshots bring them.
    #[test]
    fn the_header_shows_the_loop_s_p99_9_lateness_and_overruns_live() {
        let (mut app, mut c) = knee_app();
        c.tick();
        let mut snap = c.snapshot();
        snap.lateness = Some(thera_engine::latency::Live {
            wakeups: 12_000,
            overruns: 3,
            p99_9_us: 1258.9,
            max_us: 3700.0,
        });
        app.on_snapshot(snap);
        let mut t = Terminal::new(TestBackend::new(80, 24)).unwrap();
        t.draw(|f| view::render(f, &app)).unwrap();
        let s = text(&t);
        assert!(
            s.contains("control loop  p99.9 1.3 ms  max 3.7 ms  overruns 3 of 12000 wake-ups"),
            "{s}"
        );
    }

    /// One clock: after a pause the header shows the time the event log is
    /// written in, not the protocol's own (which the pause held still).
    #[test]
    fn the_header_and_the_event_log_keep_one_clock_across_a_pause() {
        let (mut app, mut c) = knee_app();
        let run = |c: &mut ControlLoop, app: &mut App, ticks: usize| {
            for _ in 0..ticks {
                c.tick();
            }
            app.on_snapshot(c.snapshot());
        };
        run(&mut c, &mut app, 1000);
        c.apply(2, thera_engine::control::Command::Pause(true));
        run(&mut c, &mut app, 2000);
        c.apply(3, thera_engine::control::Command::Pause(false));
        run(&mut c, &mut app, 500);
        let snap = c.snapshot();
        assert!(
            snap.t > snap.script_t + 1.9,
            "the pause held the protocol still"
        );
        app.on_event(&Event {
            t: snap.t,
            kind: EventKind::Log {
                msg: "resumed".into(),
            },
        });
        let mut t = Terminal::new(TestBackend::new(80, 24)).unwrap();
        t.draw(|f| view::render(f, &app)).unwrap();
        let s = text(&t);
        assert!(s.contains(&format!("t {:.1} s", snap.t)), "{s}");
        assert!(!s.contains(&format!("t {:.1}", snap.script_t)), "{s}");
    }

    #[test]
    fn renders_something_sensible_when_tiny_and_never_panics() {
        let (mut app, mut c) = knee_app();
        c.tick();
        app.on_snapshot(c.snapshot());
        for (w, h) in [(20, 5), (1, 1), (59, 17), (200, 60), (80, 3)] {
            let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
            t.draw(|f| view::render(f, &app)).unwrap();
            if w >= 20 && h >= 3 {
                let s = text(&t);
                assert!(s.contains("THERA"), "{w}x{h}: {s}");
            }
        }
        app.help = true;
        let mut t = Terminal::new(TestBackend::new(80, 24)).unwrap();
        t.draw(|f| view::render(f, &app)).unwrap();
        assert!(text(&t).contains("protective stop (no confirmation)"));
    }

    #[test]
    fn stop_and_quit_and_parameter_steps() {
        use super::app::Effect;
        let (mut app, mut c) = knee_app();
        c.tick();
        app.on_snapshot(c.snapshot());
        // q while running: refused with a message.
        assert_eq!(app.handle(Action::Quit), Effect::None);
        assert!(app
            .message
            .as_deref()
            .unwrap_or("")
            .contains("stop it first"));
        // Parameter step within the range.
        let (d, p) = app.selected.unwrap();
        let spec = &knee::SPEC.params[p];
        let cur = c.snapshot().devices[d].params[p];
        match app.handle(Action::StepUp) {
            Effect::SetParam { value, .. } => {
                assert!(value > cur && value <= spec.max)
            }
            e => panic!("{e:?}"),
        }
        // Stepping never leaves the range.
        let mut snap = c.snapshot();
        snap.devices[d].params[p] = spec.max;
        app.on_snapshot(snap);
        assert_eq!(app.handle(Action::StepUp), Effect::None);
        assert!(app.message.is_some());
        // Space: stop, at once.
        assert_eq!(app.handle(Action::Stop), Effect::Stop);
        assert_eq!(app.handle(Action::TogglePause), Effect::Pause(true));
        // Once stopped (the knee measured at rest), q quits.
        c.latch_all(StopCause::Operator);
        for _ in 0..600 {
            c.tick();
        }
        app.on_snapshot(c.snapshot());
        assert_eq!(
            app.state(),
            State::Stopped(StopCause::Operator.code().into())
        );
        assert_eq!(app.handle(Action::Quit), Effect::Quit);
    }

    #[test]
    fn keys_map_to_actions() {
        use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
        let k = |c| KeyEvent::new(c, KeyModifiers::NONE);
        assert_eq!(
            super::action_for(&k(KeyCode::Char(' '))),
            Some(Action::Stop)
        );
        assert_eq!(super::action_for(&k(KeyCode::Esc)), Some(Action::Stop));
        assert_eq!(
            super::action_for(&KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL)),
            Some(Action::Stop)
        );
        assert_eq!(
            super::action_for(&k(KeyCode::Char('p'))),
            Some(Action::TogglePause)
        );
        assert_eq!(
            super::action_for(&k(KeyCode::Char('q'))),
            Some(Action::Quit)
        );
        assert_eq!(super::action_for(&k(KeyCode::Char('x'))), None);
    }

    #[test]
    fn parameter_step_is_a_round_fiftieth_of_the_range() {
        assert!((App::step(0.05, 2.0) - 0.04).abs() < 1e-12);
        assert!((App::step(0.0, 250.0) - 5.0).abs() < 1e-12);
        assert!((App::step(10.0, 250.0) - 5.0).abs() < 1e-12);
    }

    /// A panic on the monitor's thread stops the session as the monitor
    /// lost (exit 8), not as an operator's stop; one on another thread does
    /// not claim the monitor was lost.
    #[test]
    fn a_panic_of_the_monitor_stops_the_session_as_the_monitor_lost() {
        use std::sync::atomic::Ordering;
        use thera_engine::session::{SessionControls, EXTERNAL_MONITOR_LOST};
        let controls = SessionControls::default();
        super::stop_on_monitor_panic(&controls);
        let elsewhere = std::thread::spawn(|| panic!("another thread"));
        assert!(elsewhere.join().is_err());
        assert!(!controls.stop.load(Ordering::SeqCst), "not the monitor's");
        let caught = std::panic::catch_unwind(|| panic!("the monitor"));
        // The default hook back, for the other tests of this binary.
        let _ = std::panic::take_hook();
        assert!(caught.is_err());
        assert!(controls.stop.load(Ordering::SeqCst));
        assert_eq!(controls.cause.load(Ordering::SeqCst), EXTERNAL_MONITOR_LOST);
    }
}
