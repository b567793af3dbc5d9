//! The SocketCAN transport on a virtual CAN interface (`vcan0`, or the one
//! `THERA_VCAN` names, when the crate is built): the master boots, reads
//! and enables a simulated drive served on a second socket of the same
//! interface. Where the machine has no such interface (no CAN support in
//! its kernel), the test is reported ignored, with how to make one.

#![cfg(all(feature = "socketcan", target_os = "linux"))]
#![allow(clippy::unwrap_used)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use thera_canopen::cia402::State as PowerState;
use thera_canopen::drive::DriveNode;
use thera_canopen::master::{Master, Timing};
use thera_canopen::sdo::Address;
use thera_canopen::socketcan::SocketCan;
use thera_canopen::transport::Transport;

#[test]
#[cfg_attr(
    not(thera_vcan),
    ignore = "no vcan0 interface here (the kernel has no CAN support); where it has: modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0, then rebuild"
)]
fn the_master_enables_a_drive_over_socketcan() {
    let interface = std::env::var("THERA_VCAN").unwrap_or_else(|_| "vcan0".into());
    let mut drive_side = SocketCan::open(&interface).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let server = std::thread::spawn(move || {
        let mut drive = DriveNode::new(9);
        while !stop2.load(Ordering::SeqCst) {
            if let Some(f) = drive_side.recv(Duration::from_millis(10)).unwrap() {
                for answer in drive.on_frame(&f) {
                    drive_side.send(&answer).unwrap();
                }
            }
        }
        drive
    });
    let mut m = Master::new(SocketCan::open(&interface).unwrap(), Timing::default());
    m.boot(&[9]).unwrap();
    assert_eq!(
        m.read(9, Address::new(0x1008, 0)).unwrap(),
        b"thera drive-sim"
    );
    m.enable(9).unwrap();
    stop.store(true, Ordering::SeqCst);
    assert_eq!(
        server.join().unwrap().power_state(),
        PowerState::OperationEnabled
    );
}

#[test]
fn an_interface_that_is_not_there_is_named_in_the_error() {
    let e = SocketCan::open("thera-none0").unwrap_err();
    assert!(
        e.to_string().contains("`thera-none0` cannot be opened"),
        "{e}"
    );
}
