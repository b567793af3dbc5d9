//! Starter: treadmill walking with lateral balance assistance. The pelvis
//! robot follows the walker transparently and uprights them, open-loop,
//! whenever the extrapolated centre of mass leaves the base of support.
//! Edit the description (these //! lines) to say what your protocol does:
//! it is recorded with every session.

// Protocol parameters: each has a default, a range and a unit. A session
// may override one with `--set name=value`; a value outside the range is
// refused before anything moves.
let bos   = param("bos_width_m", 0.20, #{ min: 0.04, max: 0.40, unit: "m", doc: "base of support width" });
let force = param("preferred_force_n", 80.0, #{ min: 10.0, max: 250.0, unit: "N", doc: "preferred plateau force of an intervention" });
let walk  = param("walk_s", 60.0, #{ min: 10.0, max: 1200.0, unit: "s", doc: "walking time" });

// The session's pelvis robot (its name in a rig file; `balance` in a dry-run).
let pelvis = device("balance");

// Narrow the envelope for this protocol: the pelvis's lateral travel.
// Limits only ever narrow what the hardware and the patient's profile allow.
pelvis.limit("position", -0.15, 0.15);

// Device parameters, checked against their ranges (see `thera api`).
pelvis.bos_width = bos;
pelvis.preferred_force = force;

// Phases are named and recorded: the monitor and the report show them.
// activity() says what the patient does (it drives the simulated patient).
activity("standing");
phase("quiet standing", || wait(5.0));

// Uprighting: transparent until the XCoM leaves the base of support.
pelvis.mode = "uprighting";
activity("walking");
phase("walking", || wait(walk));

// Stand still with the assistance still on; transparent only once standing.
activity("standing");
phase("cool-down", || wait(5.0));
pelvis.mode = "transparent";

// Recorded in the session's events, and shown in the report.
log(`interventions ${fmt(pelvis.interventions, 0)}, ${fmt(pelvis.success, 0)} successful`);
