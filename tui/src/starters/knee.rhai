//! Starter: seated knee range-of-motion exercise. The orthosis moves the
//! knee slowly between two angles with the eq. (5) virtual spring, a few
//! times, then returns it. Edit the description (these //! lines) to say
//! what your protocol does: it is recorded with every session.

// Protocol parameters: each has a default, a range and a unit. A session
// may override one with `--set name=value`; a value outside the range is
// refused before anything moves.
let low   = param("low_deg", 15.0, #{ min: 0.0, max: 60.0, unit: "deg", doc: "the exercise's extended end" });
let high  = param("high_deg", 45.0, #{ min: 10.0, max: 80.0, unit: "deg", doc: "the exercise's flexed end" });
let reps  = param("repetitions", 3, #{ min: 1, max: 20, unit: "1", doc: "movements to the flexed end and back" });
let ramp  = param("ramp_s", 8.0, #{ min: 2.0, max: 60.0, unit: "s", doc: "duration of each movement" });
let hold  = param("hold_s", 3.0, #{ min: 0.0, max: 60.0, unit: "s", doc: "hold at each end" });

// The session's knee orthosis (its name in a rig file; `knee` in a dry-run).
let knee = device("knee");

// What the patient does: seated (this drives the simulated patient).
activity("seated");

// Narrow the envelope for this protocol: the angle a little beyond the
// exercise, the interaction torque to what a seated exercise needs. Limits
// only ever narrow what the hardware and the patient's profile allow.
knee.limit("angle", 0.0, 85.0);
knee.limit("torque", -20.0, 20.0);

// Device parameters, checked against their ranges (see `thera api`).
knee.stiffness = 0.5;      // Nm/deg: the virtual spring of eq. (5)
knee.max_velocity = 20.0;  // deg/s: no ramp moves faster than this

// Position mode: the spring pulls the knee towards the reference that
// move_to ramps.
knee.mode = "position";

// Phases are named and recorded: the monitor and the report show them.
phase("approach", || knee.move_to(low, ramp));

phase("exercise", || {
    for r in 0..reps {
        // move_to blocks until the ramp ends; it returns how far the knee
        // ended from its reference.
        let off = knee.move_to(high, ramp);
        if off > 5.0 {
            log(`repetition ${r + 1}: ${fmt(off, 1)} deg short of ${high} deg`);
        }
        wait(hold);
        knee.move_to(low, ramp);
        wait(hold);
    }
});

phase("return", || knee.move_to(low, ramp));

// Recorded in the session's events, and shown in the report.
log(`exercise done at ${fmt(knee.angle, 1)} deg`);
