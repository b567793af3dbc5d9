//! The EDS shipped for the simulated drive is the one its dictionary
//! describes (`THERA_BLESS=1` rewrites it after an intended change).

#![allow(clippy::unwrap_used)]

use std::path::Path;

use thera_canopen::drive::{device_info, dictionary};

#[test]
fn the_shipped_eds_is_the_simulated_drive_s_dictionary() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("eds/thera-drive-sim.eds");
    let eds = dictionary(1).to_eds(&device_info());
    if std::env::var_os("THERA_BLESS").is_some() {
        std::fs::write(&path, &eds).unwrap();
    }
    let shipped = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        shipped == eds,
        "{} is not the simulated drive's dictionary; rewrite it with THERA_BLESS=1 cargo test -p thera-canopen --test eds",
        path.display()
    );
}
