//! `thera drive-sim`: one device of a rig as simulated CANopen nodes on a
//! real transport — its CiA 402 drives (and CiA 401 I/O node) with the
//! kind's simulated body and patient behind them, the faults of the command
//! line injected — so that a `thera run` in another process reaches them
//! as it would reach hardware. On `--bus slcan:pty` it opens a
//! pseudo-terminal, plays the USB–CAN adapter on it, and prints the path a
//! host opens.
//!
//! The nodes keep the master's time: each SYNC moves the body one control
//! period, as the loopback bus does in a dry-run, so a run against them
//! sees the same plant whatever the wall clock does. When no frame comes
//! for 20 ms, the nodes' timers run on the wall clock instead, and the
//! body moves on as the drives' targets and declared holds make it: a
//! drive watching the master's heartbeat so notices a master that died,
//! takes its abort connection option as hardware would, and drive-sim says
//! so on stderr — and, when it ends, how far and how fast each axis moved
//! from then on. What the simulated patient does (walking,
//! standing) stays the profile's: on a real bus the session's activity
//! calls reach no body.

use std::io::Write as _;
use std::path::Path;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use thera_canopen::cia402::{AbortOption, State as PowerState};
use thera_canopen::drive::{obj, Profile};
use thera_canopen::drive_sim::Fault;
use thera_canopen::nmt;
use thera_canopen::sdo::Address;
use thera_canopen::serial::SlcanAdapter;
use thera_canopen::transport::Transport;
use thera_devices::canopen::{Map, Scaling, SimulatedBus};
use thera_devices::{BuildSimulated, DEVICES};
use thera_engine::clock::Stopwatch;
use thera_engine::device::DeviceKind;
use thera_engine::patient::PatientProfile;
use thera_engine::rig::{Backend, CanopenDevice, Rig};

/// `--fault NODE:SPEC`: the node, and a fault as `drive_sim` writes it.
pub fn parse_fault(s: &str) -> Result<(u8, Fault), String> {
    let (node, spec) = s
        .split_once(':')
        .ok_or_else(|| format!("`{s}`: expected NODE:FAULT, e.g. 2:heartbeat-stop@3"))?;
    let node: u8 = node
        .parse()
        .ok()
        .filter(|n| (1..=127).contains(n))
        .ok_or_else(|| format!("`{s}`: `{node}` is not a node id (1 to 127)"))?;
    let fault = spec.parse::<Fault>().map_err(|e| e.to_string())?;
    Ok((node, fault))
}

/// A CANopen device of a rig, with its kind's map and builder.
pub struct RigDevice<'a> {
    /// Its description in the rig.
    pub dev: &'a CanopenDevice,
    /// Its kind.
    pub kind: &'static dyn DeviceKind,
    /// The kind's simulated body and controller.
    pub build: BuildSimulated,
    /// The kind's CANopen map.
    pub map: &'static Map,
    /// The rig's scaling, checked against the map.
    pub scaling: Scaling,
}

/// The CANopen device `device` of `rig` (read from `path`); anything else
/// is refused, naming the key.
pub fn canopen_device<'a>(rig: &'a Rig, path: &Path, device: &str) -> Result<RigDevice<'a>> {
    let Some(backend) = rig.devices.get(device) else {
        bail!(
            "{}: devices.{device}: the rig has no such device (it has {})",
            path.display(),
            rig.devices.keys().cloned().collect::<Vec<_>>().join(", ")
        );
    };
    let Backend::Canopen(dev) = backend else {
        bail!(
            "{}: devices.{device}: a simulated device in this rig, not a CANopen one",
            path.display()
        );
    };
    let Some((kind, build, map)) = DEVICES.iter().find(|(k, _, _)| k.spec().kind == device) else {
        bail!("no device kind `{device}`");
    };
    let Some(map) = *map else {
        bail!("the {device} has no CANopen map");
    };
    let scaling = Scaling::new(map, dev).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(RigDevice {
        dev,
        kind: *kind,
        build: *build,
        map,
        scaling,
    })
}

/// What `thera drive-sim` was asked.
pub struct Request<'a> {
    /// The rig file.
    pub rig: &'a Path,
    /// The device kind to simulate.
    pub device: &'a str,
    /// The bus to serve (`slcan:pty`).
    pub bus: &'a str,
    /// The patient behind the drives.
    pub patient: Option<&'a Path>,
    /// The body's seed.
    pub seed: u64,
    /// The session's control rate, Hz; the kind's own when none.
    pub rate: Option<f64>,
    /// Faults to inject, by node.
    pub faults: &'a [(u8, Fault)],
    /// Do not ask for real-time scheduling.
    pub no_rt: bool,
    /// Serve host after host until a signal (a session, `thera
    /// fault-reset`, the next session), instead of ending when the first
    /// host closes the channel.
    pub until_signal: bool,
}

/// Serve the device's nodes until the host closes the channel or a signal
/// ends it.
pub fn run(r: &Request<'_>) -> Result<ExitCode> {
    let rig = Rig::load(r.rig)?;
    let RigDevice {
        dev,
        kind,
        build,
        map,
        scaling,
    } = canopen_device(&rig, r.rig, r.device)?;
    if r.bus != "slcan:pty" {
        bail!(
            "--bus {}: drive-sim serves its nodes on a pseudo-terminal it opens as an slcan adapter: --bus slcan:pty",
            r.bus
        );
    }
    let patient = match r.patient {
        Some(p) => PatientProfile::load(p)?,
        None => PatientProfile::default_patient(),
    };
    let body = build(&patient, r.seed)
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .plant;
    // A session ticks at the fastest rate of its devices, so a kind with a
    // slower one is driven faster than its own when it shares a session.
    let dt = 1.0 / r.rate.unwrap_or(kind.spec().control_rate_hz);
    let mut bus = SimulatedBus::new(map, &scaling, body, dt, dev.heartbeat_ms, r.faults)
        .map_err(|e| anyhow::anyhow!("{}: {e}", r.rig.display()))?;
    let mut adapter = SlcanAdapter::pty().context("cannot open a pseudo-terminal")?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        signal_hook::flag::register(sig, stop.clone())
            .context("cannot install the signal handlers")?;
    }
    {
        // The path first, alone on its line, for the host to read.
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "slcan {}", adapter.path());
        let _ = writeln!(
            out,
            "serving the {} of {} (nodes {}) until {}",
            r.device,
            r.rig.display(),
            scaling
                .drive_nodes()
                .map(|n| n.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            if r.until_signal {
                "Ctrl-C or SIGTERM"
            } else {
                "the host closes the channel, or Ctrl-C"
            }
        );
        let _ = out.flush();
    }
    if !r.no_rt {
        // As a drive's own processor answers whatever the host's other
        // processes do: SCHED_FIFO below the control loop's, on the first
        // core (the loop takes the last).
        let rt = thera_engine::clock::setup_realtime_thread_on(0, 45);
        let _ = writeln!(
            std::io::stderr(),
            "drive-sim: real time: {}; memory {}; {}",
            rt.sched_fifo,
            rt.mlockall,
            rt.affinity
        );
    }
    let (mut syncs, mut was_open) = (0u64, false);
    // The wall time since the last frame, and how much of it the nodes
    // have been given.
    let (mut quiet, mut idled_s) = (Stopwatch::start(), 0.0);
    let mut seen = node_states(&mut bus);
    while !stop.load(Ordering::SeqCst) {
        let frames = match adapter.serve(Duration::from_millis(20)) {
            Ok(f) => f,
            // A signal interrupts the wait: it is the way out.
            Err(_) if stop.load(Ordering::SeqCst) => break,
            Err(e) => return Err(e).context("the pseudo-terminal failed"),
        };
        if frames.is_empty() {
            let q = quiet.elapsed_s();
            bus.idle(Duration::from_secs_f64((q - idled_s).max(0.0)));
            idled_s = q;
        } else {
            (quiet, idled_s) = (Stopwatch::start(), 0.0);
        }
        for f in &frames {
            if f.id() == nmt::SYNC_ID {
                syncs += 1;
            }
            bus.send(f).map_err(|e| anyhow::anyhow!("{e}"))?;
            deliver(&mut bus, &mut adapter, syncs)?;
        }
        deliver(&mut bus, &mut adapter, syncs)?;
        let now = node_states(&mut bus);
        for (before, after) in seen.iter().zip(&now) {
            if after.differs(before) {
                let _ = writeln!(std::io::stderr(), "drive-sim: {}", after.change(before));
            }
            // From the drive's own reaction to the master's loss on, what
            // the axes do is measured (and told at the end).
            if before.lost.is_none() && after.lost.is_some() && bus.motion().is_none() {
                bus.mark();
            }
        }
        seen = now;
        was_open |= adapter.is_open();
        if was_open && !adapter.is_open() && !r.until_signal {
            break;
        }
    }
    if let Some(m) = bus.motion() {
        let _ = writeln!(
            std::io::stderr(),
            "drive-sim: since the master's loss: {}",
            m.describe()
        );
    }
    let _ = writeln!(
        std::io::stderr(),
        "drive-sim: {} SYNCs served ({:.3} s of the {}); {} frames the host did not read in time dropped; {}",
        syncs,
        syncs as f64 * dt,
        r.device,
        adapter.dropped(),
        if stop.load(Ordering::SeqCst) {
            "stopped by a signal"
        } else {
            "the host closed the channel"
        }
    );
    Ok(ExitCode::SUCCESS)
}

/// Pass every frame the nodes queued to the host.
fn deliver(bus: &mut SimulatedBus, adapter: &mut SlcanAdapter, syncs: u64) -> Result<()> {
    while let Some(answer) = bus
        .recv(Duration::ZERO)
        .map_err(|e| anyhow::anyhow!("{e}"))?
    {
        adapter
            .deliver(&answer, (syncs % 60_000) as u16)
            .context("the pseudo-terminal failed")?;
    }
    Ok(())
}

/// What drive-sim reports of a node: its power state, the heartbeat it
/// watches and the one it lost (and what it does then).
#[derive(Debug, Clone, PartialEq)]
struct NodeState {
    node: u8,
    power: Option<PowerState>,
    watching: Option<u8>,
    lost: Option<u8>,
    option: Option<AbortOption>,
}

fn node_states(bus: &mut SimulatedBus) -> Vec<NodeState> {
    bus.nodes()
        .map(|n| {
            let option = n
                .dictionary()
                .get_number(Address::new(obj::ABORT_CONNECTION, 0))
                .and_then(|c| AbortOption::from_code(c as i16));
            NodeState {
                node: n.node(),
                power: (n.profile() == Profile::Drive).then(|| n.power_state()),
                watching: n.watching(),
                lost: n.heartbeat_lost(),
                option,
            }
        })
        .collect()
}

impl NodeState {
    /// What is worth a line: the power state, the watch and its loss.
    fn differs(&self, before: &NodeState) -> bool {
        (self.power, self.watching, self.lost) != (before.power, before.watching, before.lost)
    }

    /// The change from `before`, in a line.
    fn change(&self, before: &NodeState) -> String {
        let mut s = format!("node {}:", self.node);
        match (before.watching, self.watching) {
            (None, Some(m)) => {
                s += &format!(" watching the master's heartbeat (node {m})");
                if let Some(o) = self.option.filter(|_| self.power.is_some()) {
                    s += &format!(
                        ", to take abort connection option {} ({}) without it",
                        o.code(),
                        o.name()
                    );
                }
                s += ";";
            }
            (Some(_), None) => s += " no longer watching the master's heartbeat;",
            _ => {}
        }
        if let (Some(m), None) = (self.lost, before.lost) {
            s += &format!(" the master's heartbeat (node {m}) lost: EMCY 0x8130");
            if let Some(o) = self.option.filter(|_| self.power.is_some()) {
                s += &format!(", abort connection option {} ({})", o.code(), o.name());
            }
            s += ";";
        }
        if let (None, Some(m), Some(_)) = (self.lost, before.lost, self.watching) {
            s += &format!(" the master's heartbeat (node {m}) back;");
        }
        match (before.power, self.power) {
            (Some(a), Some(b)) if a != b => s += &format!(" {} -> {}", a.name(), b.name()),
            (_, Some(b)) => s += &format!(" {}", b.name()),
            _ => {}
        }
        s
    }
}
