//! thera-canopen against python-can and python-canopen, implementations of
//! CAN and CANopen that no one here wrote: python-can's candump log reader
//! reads what this crate writes, this crate reads what its writer writes,
//! its slcan interface talks to an slcan adapter written with this crate
//! across a pseudo-terminal, and python-canopen, through that adapter,
//! drives this crate's simulated drive node with its own EDS.
//!
//! These tests need python3 with python-can, python-canopen and pyserial
//! (`.ci/run` installs them); without them they fail and say so — they are
//! never skipped.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use thera_canopen::candump::{format_line, parse_line, Stamp};
use thera_canopen::frame::Frame;

fn peer(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/peer")
        .join(name)
}

/// python3, once it is known to have python-can, python-canopen and pyserial.
fn python() -> Command {
    let probe = Command::new("python3")
        .args(["-c", "import can, canopen, serial"])
        .output();
    match probe {
        Ok(o) if o.status.success() => Command::new("python3"),
        Ok(o) => panic!(
            "python-can, canopen and pyserial are needed for this test (python3 -m pip install python-can canopen pyserial): {}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!("python3 is needed for this test: {e}"),
    }
}

/// Run the candump peer (`read` or `write`) on `path`; it must succeed.
fn candump_peer(what: &str, path: &Path) -> std::process::Output {
    let out = python()
        .arg(peer("candump_peer.py"))
        .arg(what)
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("thera-canopen-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn json_lines(out: &[u8]) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn hex(data: &[u8]) -> String {
    data.iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn python_can_reads_the_candump_log_this_crate_writes() {
    let frames = [
        (
            Stamp(1_765_800_000_123_456),
            Frame::new(0x601, &[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]).unwrap(),
        ),
        (
            Stamp(1_765_800_000_124_000),
            Frame::new(0x581, &[0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]).unwrap(),
        ),
        (
            Stamp(1_765_800_000_200_001),
            Frame::new_extended(0x1ABC_DEF0, &[1, 2, 3]).unwrap(),
        ),
        (
            Stamp(1_765_800_001_000_000),
            Frame::new_remote(0x701, false, 1).unwrap(),
        ),
        (
            Stamp(1_765_800_002_000_000),
            Frame::new(0x080, &[]).unwrap(),
        ),
    ];
    let dir = scratch("candump-read");
    let path = dir.join("frames.log");
    let text: String = frames
        .iter()
        .map(|(s, f)| format_line(*s, "can0", f) + "\n")
        .collect();
    std::fs::write(&path, text).unwrap();
    let out = candump_peer("read", &path);
    let read = json_lines(&out.stdout);
    assert_eq!(read.len(), frames.len());
    for ((stamp, f), m) in frames.iter().zip(&read) {
        assert_eq!(m["id"], f.id(), "{m}");
        assert_eq!(m["extended"], f.is_extended(), "{m}");
        assert_eq!(m["remote"], f.is_remote(), "{m}");
        assert_eq!(m["channel"], "can0", "{m}");
        assert!(
            (m["t"].as_f64().unwrap() - stamp.seconds()).abs() < 1e-6,
            "{m}"
        );
        if f.is_remote() {
            assert_eq!(m["dlc"], f.len(), "{m}");
        } else {
            assert_eq!(m["data"], hex(f.data()), "{m}");
        }
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn this_crate_reads_the_candump_log_python_can_writes() {
    let dir = scratch("candump-write");
    let path = dir.join("frames.log");
    let out = candump_peer("write", &path);
    let written = json_lines(&out.stdout);
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), written.len(), "{text}");
    for (line, m) in lines.iter().zip(&written) {
        let l = parse_line(line).unwrap_or_else(|e| panic!("`{line}`: {e}"));
        assert_eq!(l.frame.id(), m["id"].as_u64().unwrap() as u32, "{line}");
        assert_eq!(l.frame.is_extended(), m["extended"], "{line}");
        assert_eq!(l.frame.is_remote(), m["remote"], "{line}");
        assert_eq!(hex(l.frame.data()), m["data"], "{line}");
        assert_eq!(l.interface, m["channel"], "{line}");
        assert!(
            l.received.is_some(),
            "python-can writes the direction flag: {line}"
        );
    }
    let _ = std::fs::remove_dir_all(dir);
}

/// An slcan adapter made of this crate's slcan reader and writer on the
/// master side of a pseudo-terminal, and python-can's slcan interface as its
/// host on the other: the host's set-up commands and frames are read as
/// python-can sends them, and the frames the adapter sends are read by
/// python-can as sent.
#[test]
fn python_can_s_slcan_host_and_this_crate_s_adapter_understand_each_other() {
    use std::io::{Read, Write};
    use thera_canopen::slcan::{encode_received, HostLine, Line, LineReader};

    let pty = nix::pty::openpty(None, None).unwrap();
    // Raw: no line discipline between the two ends (pyserial sets the same
    // on open; set first so that nothing is translated before it does).
    let mut t = nix::sys::termios::tcgetattr(&pty.slave).unwrap();
    nix::sys::termios::cfmakeraw(&mut t);
    nix::sys::termios::tcsetattr(&pty.slave, nix::sys::termios::SetArg::TCSANOW, &t).unwrap();
    let port = nix::unistd::ttyname(&pty.slave).unwrap();
    let mut master = std::fs::File::from(pty.master);
    let to_host = [
        (
            Frame::new(0x581, &[0x4B, 0x41, 0x60, 0x00, 0x37, 0x02, 0, 0]).unwrap(),
            None,
        ),
        (
            Frame::new_extended(0x0000_0123, &[0xFF]).unwrap(),
            Some(0x1234),
        ),
        (Frame::new_remote(0x702, false, 1).unwrap(), None),
        (Frame::new(0x705, &[0x05]).unwrap(), Some(59_999)),
    ];
    let mut host = python()
        .arg(peer("slcan_peer.py"))
        .arg(&port)
        .arg(to_host.len().to_string())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut reader = LineReader::new();
    let mut commands = Vec::new();
    let mut frames = Vec::new();
    let mut buf = [0u8; 256];
    let mut sent = false;
    // Until the host closes the channel after reading the frames.
    // A guard against a host that dies or never writes (not a timing
    // check): about a minute of 100 ms polls.
    let mut polls = 0;
    while !(sent && commands.last() == Some(&HostLine::Close)) {
        let mut fds = [nix::poll::PollFd::new(
            std::os::fd::AsFd::as_fd(&master),
            nix::poll::PollFlags::POLLIN,
        )];
        let ready = nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(100u16)).unwrap();
        if ready == 0 {
            if let Some(status) = host.try_wait().unwrap() {
                let out = host.wait_with_output().unwrap();
                panic!(
                    "the python-can host ended ({status}) before closing the channel: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            polls += 1;
            assert!(polls < 600, "the python-can host went silent");
            continue;
        }
        let n = master.read(&mut buf).unwrap();
        assert!(n > 0, "the host hung up");
        for line in reader.push(&buf[..n]) {
            let Line::Text(text) = line else {
                panic!("garbage from the host: {line:?}");
            };
            let parsed = HostLine::parse(&text).unwrap_or_else(|e| panic!("{e}"));
            match parsed {
                HostLine::Frame(f) => {
                    frames.push(f);
                    master.write_all(b"z\r").unwrap();
                }
                other => {
                    commands.push(other);
                    master.write_all(b"\r").unwrap();
                }
            }
        }
        if frames.len() == 5 && !sent {
            for (f, ts) in &to_host {
                master
                    .write_all(encode_received(f, *ts).as_bytes())
                    .unwrap();
            }
            sent = true;
        }
    }
    let out = host.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // What python-can sends on opening at 1 Mbit/s: close, the bit rate,
    // an empty line for the data bit rate a classic adapter lacks, open
    // (setting the bit rate), open again (opening the bus); and close at
    // the end.
    assert_eq!(
        commands,
        [
            HostLine::Close,
            HostLine::Bitrate(8),
            HostLine::Empty,
            HostLine::Open,
            HostLine::Open,
            HostLine::Close
        ]
    );
    assert_eq!(
        frames,
        [
            Frame::new(0x601, &[0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0]).unwrap(),
            Frame::new(0x000, &[0x82, 0x00]).unwrap(),
            Frame::new_extended(0x1ABC_DEF0, &[9, 8, 7]).unwrap(),
            Frame::new_remote(0x701, false, 1).unwrap(),
            Frame::new(0x080, &[]).unwrap(),
        ]
    );
    let got = json_lines(&out.stdout);
    assert_eq!(got.len(), to_host.len(), "{got:?}");
    for ((f, _), m) in to_host.iter().zip(&got) {
        assert_eq!(m["id"], f.id(), "{m}");
        assert_eq!(m["extended"], f.is_extended(), "{m}");
        assert_eq!(m["remote"], f.is_remote(), "{m}");
        assert_eq!(m["dlc"], f.len(), "{m}");
        assert_eq!(m["data"], hex(f.data()), "{m}");
    }
}

/// python-canopen, the master, with the drive's shipped EDS, through
/// python-can's slcan host and this crate's slcan adapter on a
/// pseudo-terminal, drives this crate's
/// simulated drive node: SDO reads and writes (expedited and segmented)
/// with the drive's abort codes, PDO configuration by SDO as
/// python-canopen does it, NMT, and the power state machine enabled
/// through RPDO1 and read back from TPDO1 on SYNC.
#[test]
fn python_canopen_drives_the_simulated_drive_through_slcan() {
    use std::time::Duration;
    use thera_canopen::drive::DriveNode;
    use thera_canopen::serial::SlcanAdapter;

    // The adapter is this crate's own (`thera drive-sim` serves its nodes
    // through it).
    let mut adapter = SlcanAdapter::pty().unwrap();
    let mut drive = DriveNode::new(1);
    drive
        .dictionary()
        .set_number(thera_canopen::sdo::Address::new(0x6064, 0), 123_456);
    let mut master = python()
        .arg(peer("canopen_peer.py"))
        .arg(adapter.path())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("eds/thera-drive-sim.eds"))
        .arg("1")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut booted = false;
    // Until the master ends; a guard of about a minute of 10 ms serves
    // against one that hangs (not a timing check).
    for round in 0.. {
        assert!(round < 6000, "the python-canopen master did not end");
        if master.try_wait().unwrap().is_some() {
            break;
        }
        let frames = adapter.serve(Duration::from_millis(10)).unwrap();
        if adapter.is_open() && !booted {
            // The node boots once the bus is open.
            let boot = drive.boot();
            adapter.deliver(&boot, 0).unwrap();
            booted = true;
        }
        for f in frames {
            for answer in drive.on_frame(&f) {
                adapter.deliver(&answer, 0).unwrap();
            }
        }
    }
    let out = master.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = &json_lines(&out.stdout)[0];
    assert_eq!(got["device_type"], 0x0002_0192, "{got}");
    assert_eq!(got["name"], "thera drive-sim", "a segmented upload: {got}");
    assert_eq!(
        got["identity"][1],
        thera_canopen::drive::PRODUCT_CODE,
        "{got}"
    );
    assert_eq!(got["mode_display"], 10, "{got}");
    assert_eq!(got["abort_read_only"], 0x0601_0002, "{got}");
    assert_eq!(got["abort_too_high"], 0x0609_0031, "{got}");
    assert_eq!(
        got["tpdo1_mapping"],
        serde_json::json!([2, 0x6041_0010, 0x6064_0020]),
        "{got}"
    );
    assert_eq!(
        got["tpdo1_cob_id"], 0x181,
        "valid, on the pre-defined COB-ID: {got}"
    );
    assert_eq!(
        got["statuswords"],
        serde_json::json!([0x0231, 0x0233, 0x0237]),
        "{got}"
    );
    assert_eq!(got["position"], 123_456, "{got}");
    assert_eq!(got["target_torque"], -250, "{got}");
}
