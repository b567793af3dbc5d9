//! The EDS files shipped for the simulated drive and I/O node are the ones
//! their dictionaries describe (`THERA_BLESS=1` rewrites them after an
//! intended change).

#![allow(clippy::unwrap_used)]

use std::path::Path;

use thera_canopen::drive::{device_info, dictionary, io_device_info, io_dictionary};

/// `eds` is what `file` (under `eds/`) holds; returns it.
fn shipped_is(file: &str, eds: String, what: &str) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("eds").join(file);
    if std::env::var_os("THERA_BLESS").is_some() {
        std::fs::write(&path, &eds).unwrap();
    }
    let shipped = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        shipped == eds,
        "{} is not the {what}'s dictionary; rewrite it with THERA_BLESS=1 cargo test -p thera-canopen --test eds",
        path.display()
    );
    eds
}

#[test]
fn the_shipped_eds_is_the_simulated_drive_s_dictionary() {
    let eds = shipped_is(
        "thera-drive-sim.eds",
        dictionary(1).to_eds(&device_info()),
        "simulated drive",
    );
    assert!(
        eds.contains("DefaultValue=0x20192"),
        "device type 0x00020192"
    );
}

#[test]
fn the_shipped_eds_is_the_simulated_io_node_s_dictionary() {
    let eds = shipped_is(
        "thera-io-sim.eds",
        io_dictionary(1).to_eds(&io_device_info()),
        "simulated I/O node",
    );
    assert!(eds.contains("[6401]\nParameterName=Read analogue input 16-bit\nObjectType=0x8\n"));
    assert!(
        eds.contains("DefaultValue=0x40191"),
        "device type 0x00040191"
    );
}
