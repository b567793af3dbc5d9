//! Starter: ankle range-of-motion exercise on the tripod platform. The
//! platform moves the foot into dorsiflexion and plantarflexion, then
//! eversion and inversion, a few times each, inside a range narrower than
//! the patient's. Edit the description (these //! lines) to say what your
//! protocol does: it is recorded with every session.

// Protocol parameters: each has a default, a range and a unit. A session
// may override one with `--set name=value`; a value outside the range is
// refused before anything moves.
let dorsi  = param("dorsi_deg", 10.0, #{ min: 2.0, max: 25.0, unit: "deg", doc: "dorsi/plantarflexion amplitude" });
let evert  = param("eversion_deg", 6.0, #{ min: 2.0, max: 15.0, unit: "deg", doc: "eversion/inversion amplitude" });
let reps   = param("repetitions", 2, #{ min: 1, max: 20, unit: "1", doc: "movements each way per axis" });
let speed  = param("speed_deg_s", 10.0, #{ min: 2.0, max: 30.0, unit: "deg/s", doc: "movement speed" });

// The session's ankle platform (its name in a rig file; `ankle` in a dry-run).
let ank = device("ankle");

// What the patient does: seated with the foot on the platform.
activity("seated");

// Narrow the envelope for this protocol: the joint angles a little beyond
// the exercise. Limits only ever narrow what the hardware and the patient's
// profile allow.
ank.limit("dorsi", -30.0, 30.0);
ank.limit("eversion", -18.0, 18.0);

// Device parameters, checked against their ranges (see `thera api`).
ank.max_speed = speed;     // deg/s: no reference moves faster than this

// Position mode: the platform tracks the (dorsi, eversion) reference that
// move_to ramps.
ank.mode = "position";

// One movement to (dorsi, eversion) at the exercise speed; move_to blocks
// until it ends and returns how far the foot ended from its reference.
fn step_to(ank, d, e, speed) {
    let dist = max(abs(d - ank.ref_dorsi), abs(e - ank.ref_eversion));
    ank.move_to(d, e, max(dist / speed, 0.5))
}

// Phases are named and recorded: the monitor and the report show them.
phase("dorsi/plantar", || {
    for r in 0..reps {
        step_to(ank, dorsi, 0.0, speed);
        step_to(ank, -dorsi, 0.0, speed);
    }
    step_to(ank, 0.0, 0.0, speed);
});

phase("eversion/inversion", || {
    for r in 0..reps {
        step_to(ank, 0.0, evert, speed);
        step_to(ank, 0.0, -evert, speed);
    }
    step_to(ank, 0.0, 0.0, speed);
});

// Recorded in the session's events, and shown in the report.
log(`exercise done at ${fmt(ank.dorsi, 1)} deg dorsi, ${fmt(ank.eversion, 1)} deg eversion`);
