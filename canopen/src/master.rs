//! The CANopen master's services over a [`Transport`] (CiA 301 and the
//! CiA 402 enable sequence), each bounded by a number of waits of the
//! transport's timeout, never by a clock read here:
//!
//! - SDO reads and writes of a node, with the node's abort codes decoded;
//! - the boot-up: reset communication, wait for every node's boot-up
//!   message, then pre-operational;
//! - PDO configuration by SDO in the order of CiA 301, read back and
//!   compared;
//! - the mode of operation written to 0x6060 and confirmed from 0x6061;
//! - enabling a CiA 402 drive one transition at a time, each read back from
//!   the statusword before the next, a fault left for the operator.

use std::time::Duration;

use thiserror::Error;

use crate::cia402::{self, Enable, State as PowerState};
use crate::frame::Frame;
use crate::nmt::{self, Command as Nmt, Emergency, State as NmtState};
use crate::pdo::{self, Direction};
use crate::sdo::{AbortCode, Address, Client, SdoError, Step};
use crate::transport::{Transport, TransportError};

/// Why a master service failed.
#[derive(Debug, Error)]
pub enum MasterError {
    /// An SDO transfer failed.
    #[error("node {node}: {source}")]
    Sdo {
        /// The node.
        node: u8,
        /// What failed.
        source: SdoError,
    },
    /// No answer came in time.
    #[error("node {node}: {what}: no answer within {waited_ms} ms")]
    Timeout {
        /// The node.
        node: u8,
        /// What was waited for.
        what: String,
        /// How long, ms.
        waited_ms: u64,
    },
    /// A drive did not reach the state it was commanded to.
    #[error("node {node}: commanded towards {target} but the drive stayed in {reached} (statusword {statusword:#06x}) for {waited_ms} ms")]
    Transition {
        /// The node.
        node: u8,
        /// The state it was commanded to.
        target: &'static str,
        /// The state it showed last.
        reached: &'static str,
        /// Its last statusword.
        statusword: u16,
        /// How long, ms.
        waited_ms: u64,
    },
    /// A value came back with another size than its type's.
    #[error("node {node}: {address} answered {got} bytes where its type has {wanted}")]
    Size {
        /// The node.
        node: u8,
        /// The object read.
        address: Address,
        /// The bytes it answered.
        got: usize,
        /// The bytes its type has.
        wanted: usize,
    },
    /// The drive is in Fault: a reset is an operator's action.
    #[error("node {node}: the drive is in Fault (error code {error_code:#06x}); a fault reset is an operator's action")]
    Fault {
        /// The node.
        node: u8,
        /// Its error code (0x603F).
        error_code: u16,
    },
    /// A read-back differs from what was written.
    #[error("node {node}: {address} reads back {read:?} after {written:?} was written")]
    Verify {
        /// The node.
        node: u8,
        /// The entry.
        address: Address,
        /// What was written.
        written: Vec<u8>,
        /// What was read back.
        read: Vec<u8>,
    },
    /// The drive did not take the mode of operation.
    #[error("node {node}: mode of operation {wanted} written, the drive shows {shown}")]
    Mode {
        /// The node.
        node: u8,
        /// The mode written.
        wanted: i8,
        /// The mode shown (0x6061).
        shown: i8,
    },
    /// The bus failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// How long the master waits, as counts of the transport's wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timing {
    /// One wait on the transport.
    pub poll: Duration,
    /// Waits for an SDO answer.
    pub sdo_polls: u32,
    /// Waits for every boot-up message.
    pub boot_polls: u32,
    /// Reads of the statusword before a transition counts as not taken.
    pub transition_polls: u32,
}

impl Default for Timing {
    /// 1 ms waits; SDO 500 ms, boot-up 3 s, a transition 200 reads.
    fn default() -> Timing {
        Timing {
            poll: Duration::from_millis(1),
            sdo_polls: 500,
            boot_polls: 3000,
            transition_polls: 200,
        }
    }
}

/// A CANopen master on one bus.
pub struct Master<T: Transport> {
    bus: T,
    timing: Timing,
    /// Frames received while waiting for something else (heartbeats, EMCY,
    /// PDOs), for the caller to take.
    pending: Vec<Frame>,
    /// Emergencies received, in order.
    emergencies: Vec<Emergency>,
}

impl<T: Transport> Master<T> {
    /// A master on `bus`.
    pub fn new(bus: T, timing: Timing) -> Master<T> {
        Master {
            bus,
            timing,
            pending: Vec::new(),
            emergencies: Vec::new(),
        }
    }

    /// The bus (to send process data and SYNC).
    pub fn bus(&mut self) -> &mut T {
        &mut self.bus
    }

    /// Frames received while a service waited, taken.
    pub fn take_pending(&mut self) -> Vec<Frame> {
        std::mem::take(&mut self.pending)
    }

    /// Emergencies received so far, taken.
    pub fn take_emergencies(&mut self) -> Vec<Emergency> {
        std::mem::take(&mut self.emergencies)
    }

    fn ms(&self, polls: u32) -> u64 {
        (self.timing.poll * polls).as_millis() as u64
    }

    /// The next frame, keeping emergencies aside.
    fn recv(&mut self) -> Result<Option<Frame>, MasterError> {
        let f = self.bus.recv(self.timing.poll)?;
        if let Some(f) = &f {
            if let Some(e) = Emergency::parse(f) {
                self.emergencies.push(e);
            }
        }
        Ok(f)
    }

    fn transfer(
        &mut self,
        node: u8,
        mut client: Client,
        first: Frame,
        what: &str,
    ) -> Result<Vec<u8>, MasterError> {
        self.bus.send(&first)?;
        let mut waited = 0;
        loop {
            let Some(f) = self.recv()? else {
                waited += 1;
                if waited >= self.timing.sdo_polls {
                    let abort = client.abort(AbortCode::TIMEOUT);
                    self.bus.send(&abort)?;
                    return Err(MasterError::Timeout {
                        node,
                        what: what.to_string(),
                        waited_ms: self.ms(waited),
                    });
                }
                continue;
            };
            if f.id() != client.response_id() {
                self.pending.push(f);
                continue;
            }
            match client.on_response(&f) {
                Ok(Step::Send(next)) => {
                    self.bus.send(&next)?;
                    waited = 0;
                }
                Ok(Step::Done(v)) => return Ok(v),
                Err((source, abort)) => {
                    if let Some(a) = abort {
                        self.bus.send(&a)?;
                    }
                    return Err(MasterError::Sdo { node, source });
                }
            }
        }
    }

    /// Read `address` of `node` by SDO.
    pub fn read(&mut self, node: u8, address: Address) -> Result<Vec<u8>, MasterError> {
        let mut c = Client::new(node);
        let first = c.upload(address);
        self.transfer(node, c, first, &format!("SDO read of {address}"))
    }

    /// Read `address` of `node` by SDO as a value of exactly `N` bytes
    /// (its type's size): a shorter or longer answer is refused, never
    /// padded with zeros or cut into a value.
    pub fn read_exact<const N: usize>(
        &mut self,
        node: u8,
        address: Address,
    ) -> Result<[u8; N], MasterError> {
        let v = self.read(node, address)?;
        <[u8; N]>::try_from(v.as_slice()).map_err(|_| MasterError::Size {
            node,
            address,
            got: v.len(),
            wanted: N,
        })
    }

    /// Write `value` to `address` of `node` by SDO.
    pub fn write(&mut self, node: u8, address: Address, value: &[u8]) -> Result<(), MasterError> {
        let mut c = Client::new(node);
        let first = c.download(address, value);
        self.transfer(node, c, first, &format!("SDO write of {address}"))
            .map(|_| ())
    }

    /// Reset communication of `nodes` and wait for each one's boot-up
    /// message; they are then pre-operational.
    pub fn boot(&mut self, nodes: &[u8]) -> Result<(), MasterError> {
        let mut missing: Vec<u8> = nodes.to_vec();
        for n in nodes {
            self.bus.send(&Nmt::ResetCommunication.frame(*n))?;
        }
        let mut waited = 0;
        while !missing.is_empty() {
            match self.recv()? {
                Some(f) => match NmtState::parse_heartbeat(&f) {
                    Some((n, NmtState::BootUp)) => missing.retain(|m| *m != n),
                    _ => self.pending.push(f),
                },
                None => {
                    waited += 1;
                    if waited >= self.timing.boot_polls {
                        return Err(MasterError::Timeout {
                            node: missing[0],
                            what: format!("boot-up message after reset communication (nodes {missing:?} silent)"),
                            waited_ms: self.ms(waited),
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// Send an NMT command to `node` (0: all).
    pub fn nmt(&mut self, cmd: Nmt, node: u8) -> Result<(), MasterError> {
        self.bus.send(&cmd.frame(node))?;
        Ok(())
    }

    /// Configure PDO `n` of `node` (CiA 301 order) and read every value
    /// back.
    pub fn configure_pdo(
        &mut self,
        node: u8,
        direction: Direction,
        n: u16,
        cob_id: u32,
        transmission: pdo::Transmission,
        entries: &[pdo::Entry],
    ) -> Result<(), MasterError> {
        let writes = pdo::configuration(direction, n, cob_id, transmission, entries);
        for (a, v) in &writes {
            self.write(node, *a, v)?;
        }
        // The final state of each entry written is what must read back.
        let mut finals: Vec<(Address, Vec<u8>)> = Vec::new();
        for (a, v) in writes {
            finals.retain(|(b, _)| *b != a);
            finals.push((a, v));
        }
        for (a, v) in finals {
            self.verify(node, a, v)?;
        }
        Ok(())
    }

    /// Read `address` of `node` back and compare it with `written`.
    fn verify(&mut self, node: u8, address: Address, written: Vec<u8>) -> Result<(), MasterError> {
        let read = self.read(node, address)?;
        if read != written {
            return Err(MasterError::Verify {
                node,
                address,
                written,
                read,
            });
        }
        Ok(())
    }

    /// Write `value` to `address` of `node` and read it back.
    pub fn write_verified(
        &mut self,
        node: u8,
        address: Address,
        value: &[u8],
    ) -> Result<(), MasterError> {
        self.write(node, address, value)?;
        self.verify(node, address, value.to_vec())
    }

    /// Make `node` watch the master: its heartbeat consumer (0x1016 sub 1)
    /// on the heartbeat of node id `master` with `consumer_ms`, and, for a
    /// drive, what a quick stop does (0x605A), what Shutdown and a fault do
    /// (0x605B = [`cia402::SHUTDOWN_AT_ONCE`], 0x605E =
    /// [`cia402::FAULT_QUICK_STOP_RAMP`]) and what it does when that
    /// heartbeat is lost (0x6007); each read back. A drive so set stops on
    /// its own when the master dies, and a quick stop, the master's or its
    /// own, ends as 0x605A says rather than as the drive's default.
    pub fn watch_master(
        &mut self,
        node: u8,
        master: u8,
        consumer_ms: u16,
        option: Option<(cia402::QuickStopOption, cia402::AbortOption)>,
    ) -> Result<(), MasterError> {
        // What to do first, then the watch that does it.
        if let Some((quick_stop, abort)) = option {
            self.write_verified(
                node,
                Address::new(cia402::QUICK_STOP_OPTION, 0),
                &quick_stop.code().to_le_bytes(),
            )?;
            self.write_verified(
                node,
                Address::new(cia402::SHUTDOWN_OPTION, 0),
                &cia402::SHUTDOWN_AT_ONCE.to_le_bytes(),
            )?;
            self.write_verified(
                node,
                Address::new(cia402::FAULT_REACTION_OPTION, 0),
                &cia402::FAULT_QUICK_STOP_RAMP.to_le_bytes(),
            )?;
            self.write_verified(
                node,
                Address::new(cia402::ABORT_CONNECTION, 0),
                &abort.code().to_le_bytes(),
            )?;
        }
        let entry = u32::from(master) << 16 | u32::from(consumer_ms);
        self.write_verified(
            node,
            Address::new(nmt::CONSUMER_HEARTBEAT, 1),
            &entry.to_le_bytes(),
        )
    }

    /// Stop `node` watching the master's heartbeat (0x1016 sub 1 = 0), as
    /// a session's orderly end does before its heartbeat stops.
    pub fn unwatch_master(&mut self, node: u8) -> Result<(), MasterError> {
        self.write(
            node,
            Address::new(nmt::CONSUMER_HEARTBEAT, 1),
            &0u32.to_le_bytes(),
        )
    }

    /// Send the master's own heartbeat as node `master` (operational).
    pub fn heartbeat(&mut self, master: u8) -> Result<(), MasterError> {
        self.bus.send(&NmtState::Operational.heartbeat(master))?;
        Ok(())
    }

    /// Write the mode of operation and wait until the drive shows it.
    pub fn set_mode(&mut self, node: u8, mode: cia402::Mode) -> Result<(), MasterError> {
        let code = mode.code();
        self.write(
            node,
            Address::new(cia402::MODES_OF_OPERATION, 0),
            &[code as u8],
        )?;
        let mut shown = 0;
        for _ in 0..self.timing.transition_polls.max(1) {
            let [b] =
                self.read_exact::<1>(node, Address::new(cia402::MODES_OF_OPERATION_DISPLAY, 0))?;
            shown = b as i8;
            if shown == code {
                return Ok(());
            }
        }
        Err(MasterError::Mode {
            node,
            wanted: code,
            shown,
        })
    }

    /// The drive's statusword and state.
    pub fn power_state(&mut self, node: u8) -> Result<(u16, Option<PowerState>), MasterError> {
        let sw = u16::from_le_bytes(self.read_exact(node, Address::new(cia402::STATUSWORD, 0))?);
        Ok((sw, PowerState::from_statusword(sw)))
    }

    /// Enable the drive: from the state read, one controlword at a time,
    /// each transition read back from the statusword before the next. A
    /// drive in Fault is refused (its error code in the error); one that
    /// does not take a transition within the reads allowed is refused with
    /// the state it stayed in.
    pub fn enable(&mut self, node: u8) -> Result<(), MasterError> {
        let mut stuck = 0;
        let mut last: Option<PowerState> = None;
        loop {
            let (sw, state) = self.power_state(node)?;
            let name = state.map_or("no state of the profile", PowerState::name);
            if state != last {
                stuck = 0;
                last = state;
            }
            let step = match state {
                Some(s) => cia402::enable_step(s),
                None => Enable::Wait,
            };
            let target = match step {
                Enable::Done => return Ok(()),
                Enable::Faulted => {
                    // In Fault whatever its error code says (0 when it
                    // cannot be read).
                    let code = self.read_exact(node, Address::new(cia402::ERROR_CODE, 0));
                    return Err(MasterError::Fault {
                        node,
                        error_code: code.map(u16::from_le_bytes).unwrap_or_default(),
                    });
                }
                Enable::Send(cmd) => {
                    // Once per state reached: re-sent only if the drive
                    // shows the same state after its reads ran out.
                    if stuck == 0 {
                        self.write(
                            node,
                            Address::new(cia402::CONTROLWORD, 0),
                            &cmd.word().to_le_bytes(),
                        )?;
                    }
                    match cmd {
                        cia402::Command::Shutdown => "Ready to switch on",
                        cia402::Command::SwitchOn => "Switched on",
                        cia402::Command::EnableOperation => "Operation enabled",
                        _ => "Switch on disabled",
                    }
                }
                Enable::Wait => "the next state",
            };
            stuck += 1;
            if stuck > self.timing.transition_polls {
                return Err(MasterError::Transition {
                    node,
                    target,
                    reached: name,
                    statusword: sw,
                    waited_ms: self.ms(stuck),
                });
            }
            // Give the drive a wait before reading again.
            if let Some(f) = self.recv()? {
                self.pending.push(f);
            }
        }
    }

    /// Reset a drive's fault — an operator's action, never taken by the
    /// master on its own: the error code read (0x603F), bit 7 of the
    /// controlword cleared and then set (its rising edge is the reset),
    /// and the statusword read until the drive has left Fault. Returns the
    /// error code it had (none when it was not in Fault) and the state it
    /// is in; a drive that stays in Fault is an error with its statusword.
    pub fn fault_reset(&mut self, node: u8) -> Result<(Option<u16>, PowerState), MasterError> {
        let (sw, state) = self.power_state(node)?;
        if state != Some(PowerState::Fault) {
            return Ok((
                None,
                state.ok_or(MasterError::Transition {
                    node,
                    target: "a state of the profile",
                    reached: "no state of the profile",
                    statusword: sw,
                    waited_ms: 0,
                })?,
            ));
        }
        let code = u16::from_le_bytes(self.read_exact(node, Address::new(cia402::ERROR_CODE, 0))?);
        let cw = Address::new(cia402::CONTROLWORD, 0);
        self.write(node, cw, &0u16.to_le_bytes())?;
        self.write(node, cw, &cia402::Command::FaultReset.word().to_le_bytes())?;
        let mut last = sw;
        for polls in 0..=self.timing.transition_polls {
            let (sw, state) = self.power_state(node)?;
            last = sw;
            match state {
                Some(PowerState::Fault) => {}
                Some(s) => return Ok((Some(code), s)),
                None => {}
            }
            if polls < self.timing.transition_polls {
                if let Some(f) = self.recv()? {
                    self.pending.push(f);
                }
            }
        }
        Err(MasterError::Transition {
            node,
            target: "out of Fault (fault reset)",
            reached: "Fault",
            statusword: last,
            waited_ms: self.ms(self.timing.transition_polls),
        })
    }

    /// Send SYNC.
    pub fn sync(&mut self) -> Result<(), MasterError> {
        self.bus.send(&nmt::sync())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drive::DriveNode;
    use crate::transport::Loopback;

    /// Drive nodes served on their own thread on the loopback bus until the
    /// master's end of it closes.
    fn serve(mut drives: Vec<DriveNode>) -> (Loopback, std::thread::JoinHandle<Vec<DriveNode>>) {
        let mut ends = Loopback::bus(2);
        let master = ends.remove(0);
        let mut bus = ends.remove(0);
        let t = std::thread::spawn(move || {
            while let Ok(f) = bus.recv(Duration::from_secs(5)) {
                let Some(f) = f else { break };
                for d in drives.iter_mut() {
                    for answer in d.on_frame(&f) {
                        if bus.send(&answer).is_err() {
                            return drives;
                        }
                    }
                }
            }
            drives
        });
        (master, t)
    }

    #[test]
    fn a_drive_is_booted_configured_and_enabled_by_its_statusword() {
        let (bus, t) = serve(vec![DriveNode::new(2), DriveNode::new(3)]);
        let mut m = Master::new(bus, Timing::default());
        m.boot(&[2, 3]).unwrap();
        assert_eq!(
            m.read(2, Address::new(0x1000, 0)).unwrap(),
            0x0002_0192u32.to_le_bytes()
        );
        assert_eq!(
            m.read(3, Address::new(0x1008, 0)).unwrap(),
            b"thera drive-sim"
        );
        let tx = [
            pdo::Entry::new(0x6041, 0, 16),
            pdo::Entry::new(0x6064, 0, 32),
        ];
        m.configure_pdo(
            2,
            Direction::Transmit,
            0,
            0x182,
            pdo::Transmission::OnSync,
            &tx,
        )
        .unwrap();
        m.set_mode(2, cia402::Mode::CyclicTorque).unwrap();
        m.enable(2).unwrap();
        assert_eq!(
            m.power_state(2).unwrap().1,
            Some(PowerState::OperationEnabled)
        );
        m.nmt(Nmt::Start, 2).unwrap();
        m.sync().unwrap();
        // The TPDO arrives (with node 3's nothing: its PDOs are invalid).
        let mut tpdo = None;
        for _ in 0..100 {
            if let Some(f) = m.recv().unwrap() {
                if f.id() == 0x182 {
                    tpdo = Some(f);
                    break;
                }
            }
        }
        let tpdo = tpdo.expect("TPDO1 on SYNC");
        assert_eq!(
            PowerState::from_statusword(u16::from_le_bytes([tpdo.data()[0], tpdo.data()[1]])),
            Some(PowerState::OperationEnabled)
        );
        let e = m.read(2, Address::new(0x2000, 0)).unwrap_err();
        assert_eq!(e.to_string(), "node 2: 0x2000:00: the node aborted: SDO abort 0x06020000: object does not exist in the object dictionary");
        drop(m);
        t.join().unwrap();
    }

    #[test]
    fn a_silent_node_a_faulted_drive_and_a_stuck_one_are_refused_with_what_was_read() {
        let mut faulted = DriveNode::new(4);
        faulted.fault(0x2310);
        let mut stuck = DriveNode::new(5);
        stuck.refuse_enable(true);
        let (bus, t) = serve(vec![faulted, stuck]);
        let timing = Timing {
            poll: Duration::from_millis(1),
            sdo_polls: 50,
            boot_polls: 50,
            transition_polls: 5,
        };
        let mut m = Master::new(bus, timing);
        let e = m.boot(&[4, 5, 9]).unwrap_err();
        assert!(e.to_string().contains("nodes [9] silent"), "{e}");
        let e = m.read(9, Address::new(0x1000, 0)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "node 9: SDO read of 0x1000:00: no answer within 50 ms"
        );
        let e = m.enable(4).unwrap_err();
        assert_eq!(e.to_string(), "node 4: the drive is in Fault (error code 0x2310); a fault reset is an operator's action");
        let e = m.enable(5).unwrap_err();
        assert!(
            e.to_string().starts_with("node 5: commanded towards Operation enabled but the drive stayed in Switched on (statusword 0x0233)"),
            "{e}"
        );
        drop(m);
        t.join().unwrap();
    }

    #[test]
    fn a_fault_is_reset_only_when_asked_and_read_back() {
        let mut d = DriveNode::new(2);
        d.boot();
        let _ = d.fault(0x2310);
        let (bus, server) = serve(vec![d]);
        let mut m = Master::new(bus, Timing::default());
        let e = m.enable(2).unwrap_err();
        assert!(
            e.to_string()
                .contains("a fault reset is an operator's action"),
            "{e}"
        );
        assert_eq!(
            m.fault_reset(2).unwrap(),
            (Some(0x2310), PowerState::SwitchOnDisabled)
        );
        assert_eq!(
            m.fault_reset(2).unwrap(),
            (None, PowerState::SwitchOnDisabled),
            "nothing to reset"
        );
        m.enable(2).unwrap();
        drop(m);
        let drives = server.join().unwrap();
        assert_eq!(drives[0].power_state(), PowerState::OperationEnabled);
    }
}
