//! Whether this machine has a virtual CAN interface (`vcan0`) for the
//! SocketCAN test: `cfg(thera_vcan)` where it has, so that the test runs
//! there and is reported ignored — not passed — where it has not.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(thera_vcan)");
    println!("cargo::rerun-if-changed=/sys/class/net");
    println!("cargo::rerun-if-env-changed=THERA_VCAN");
    let interface = std::env::var("THERA_VCAN").unwrap_or_else(|_| "vcan0".into());
    if std::path::Path::new("/sys/class/net")
        .join(&interface)
        .exists()
    {
        println!("cargo::rustc-cfg=thera_vcan");
    }
}
