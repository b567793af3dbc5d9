//! The supervisor's promises hold in seconds at any control rate: every
//! device kind, run at 500 Hz and at 2 kHz, reaches its stop's safe state
//! within its bound (a bound and settling time stated in seconds, with
//! tolerances of the tick's own length), and a sensor that falls silent is
//! stale after [`STALE_S`] whatever the rate — not after a count of ticks
//! that meant 10 ms only at 1 kHz.

use thera_devices::{ankle, balance, knee, moonwalker};
use thera_engine::device::{DeviceParts, Plant, SenseStatus};
use thera_engine::event::EventKind;
use thera_engine::patient::PatientProfile;
use thera_engine::supervisor::{Fault, StopCause, STALE_S};

mod common;

type Build = fn(&PatientProfile, u64) -> Result<DeviceParts, thera_engine::device::DeviceError>;

const KINDS: [(&str, Build); 4] = [
    ("knee", knee::build_simulated),
    ("balance", balance::build_simulated),
    ("ankle", ankle::build_simulated),
    ("moonwalker", moonwalker::build_simulated),
];

const RATES: [f64; 2] = [500.0, 2000.0];

/// A plant whose samples stop coming (the same sequence number, the last
/// values) from `silent_from` samples on.
struct FallsSilent {
    inner: Box<dyn Plant>,
    silent_from: u64,
    n: u64,
    last: Option<SenseStatus>,
}

impl Plant for FallsSilent {
    fn sensor_names(&self) -> &'static [&'static str] {
        self.inner.sensor_names()
    }
    fn sense(&mut self, out: &mut [f64]) -> SenseStatus {
        self.n += 1;
        match self.last {
            Some(s) if self.n > self.silent_from => s,
            _ => {
                let s = self.inner.sense(out);
                self.last = Some(s);
                s
            }
        }
    }
    fn actuate(&mut self, c: &[f64], dt: f64) {
        self.inner.actuate(c, dt)
    }
    fn set_activity(&mut self, a: thera_engine::device::Activity) {
        self.inner.set_activity(a)
    }
    fn is_simulated(&self) -> bool {
        true
    }
}

#[test]
fn every_device_reaches_its_safe_state_within_its_bound_at_500_hz_and_2_khz() {
    for (name, build) in KINDS {
        for rate in RATES {
            let parts = build(&PatientProfile::default_patient(), 1).unwrap();
            let spec = parts.kind.spec();
            let (mut c, rx) = common::rig_at(parts.kind, parts.controller, parts.plant, rate);
            let ticks = |s: f64| (s * rate).round() as usize;
            for _ in 0..ticks(1.0) {
                c.tick();
            }
            c.latch_all(StopCause::Operator);
            let ev = common::assert_stop_within_bound(
                &mut c,
                &rx,
                ticks(spec.stop.bound_s + spec.stop.settle_s + 0.1),
            );
            assert!(
                !ev.iter().any(|e| matches!(e, EventKind::Safety { .. })),
                "{name} at {rate} Hz: {ev:?}"
            );
        }
    }
}

#[test]
fn a_silent_sensor_is_stale_after_the_same_time_at_500_hz_and_2_khz() {
    for (name, build) in KINDS {
        for rate in RATES {
            let parts = build(&PatientProfile::default_patient(), 1).unwrap();
            let silent_from = (0.5 * rate) as u64;
            let plant = Box::new(FallsSilent {
                inner: parts.plant,
                silent_from,
                n: 0,
                last: None,
            });
            let (mut c, rx) = common::rig_at(parts.kind, parts.controller, plant, rate);
            common::run_until_stop(&mut c, (rate as usize) * 2);
            // The last fresh sample came at tick `silent_from - 1`; the
            // stop is latched in the tick that finds the bound spanned.
            let silent_s = c.t() - (silent_from - 1) as f64 / rate;
            let ev = common::events(&rx);
            let ticks = ev
                .iter()
                .find_map(|e| match e {
                    EventKind::Safety {
                        fault: Fault::StaleSensor { ticks, .. },
                        ..
                    } => Some(*ticks),
                    _ => None,
                })
                .unwrap_or_else(|| panic!("{name} at {rate} Hz: a stale-sensor stop: {ev:?}"));
            let stale_s = f64::from(ticks) / rate;
            assert!(
                (STALE_S - 1e-9..STALE_S + 1.0 / rate).contains(&stale_s),
                "{name} at {rate} Hz: stale after {stale_s} s ({ticks} ticks), {silent_s} s silent"
            );
        }
    }
}
