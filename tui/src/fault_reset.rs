//! `thera fault-reset`: reset the faults of a rig device's drives — the
//! operator's explicit action after a drive fault stopped a session, never
//! taken by a session on its own. It opens the device's real bus, boots
//! its nodes, and for each drive reads its state and error code, resets a
//! fault by the controlword's bit 7, and reads the statusword back.

use std::path::Path;
use std::process::ExitCode;

use std::io::Write as _;

use anyhow::Result;
use thera_canopen::master::{Master, Timing};
use thera_canopen::nmt;
use thera_devices::canopen::open_bus;
use thera_engine::rig::Rig;

/// Reset the drives of `device` in the rig at `rig_path` (on `bus` when
/// given); exit 0 when every drive is out of Fault.
pub fn run(rig_path: &Path, device: &str, bus: Option<&str>) -> Result<ExitCode> {
    let mut rig = Rig::load(rig_path)?;
    if let Some(spec) = bus {
        rig.override_bus(spec)?;
    }
    let d = crate::drive_sim::canopen_device(&rig, rig_path, device)?;
    let nodes: Vec<u8> = d.scaling.drive_nodes().collect();
    let bus = open_bus(d.dev).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut master = Master::new(bus, Timing::default());
    master.boot(&nodes).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut all_clear = true;
    for node in nodes {
        match master.fault_reset(node) {
            Ok((None, state)) => say(format!("node {node}: not in Fault ({})", state.name())),
            Ok((Some(code), state)) => say(format!(
                "node {node}: fault {code:#06x} ({}) reset; now {}",
                nmt::known_code(code).unwrap_or("no meaning known for this code"),
                state.name()
            )),
            Err(e) => {
                all_clear = false;
                say(format!("node {node}: NOT RESET: {e}"));
            }
        }
    }
    Ok(if all_clear {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(thera_engine::outcome::exit::SETUP as u8)
    })
}

/// One line to stdout, best effort (a closed stdout must not end the
/// command half way with a panic).
fn say(line: String) {
    let _ = writeln!(std::io::stdout(), "{line}");
}
