//! Starter: supported walking with MoonWalker. Calibrate the foot pressure
//! sensors while the walker shifts weight, then walk on level ground with
//! the beam sharing the balancer's force towards the stance leg. Edit the
//! description (these //! lines) to say what your protocol does: it is
//! recorded with every session.

// Protocol parameters: each has a default, a range and a unit. A session
// may override one with `--set name=value`; a value outside the range is
// refused before anything moves.
let calib = param("calibration_s", 10.0, #{ min: 4.0, max: 60.0, unit: "s", doc: "weight shifting for the calibration" });
let walk  = param("walk_s", 30.0, #{ min: 5.0, max: 600.0, unit: "s", doc: "level walking" });
let tau   = param("tau", 0.15, #{ min: 0.0, max: 0.5, unit: "1", doc: "step width of f(eta), eq. (14)" });

// The session's MoonWalker (its name in a rig file; `moonwalker` in a dry-run).
let mw = device("moonwalker");

// Narrow the envelope for this protocol: the balancer's force. Limits
// only ever narrow what the hardware and the patient's profile allow. (The
// beam's travel keeps the hardware's: support drives it to its ends.)
mw.limit("f_b", -20.0, 300.0);

// Device parameters, checked against their ranges (see `thera api`).
mw.tau = tau;

// Phases are named and recorded: the monitor and the report show them.
// activity() says what the patient does (it drives the simulated patient).
activity("standing");
mw.mode = "center";                    // the beam held at the centre
phase("calibration", || mw.calibrate(calib));

// Support: the beam follows the walker's weight shift (eq. 14).
mw.mode = "support";
activity("walking");
phase("level walking", || wait(walk));

activity("standing");
mw.mode = "center";
wait(2.0);

// Recorded in the session's events, and shown in the report.
log(`actuator work ${fmt(mw.work, 1)} J`);
