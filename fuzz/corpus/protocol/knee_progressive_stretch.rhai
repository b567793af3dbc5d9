//! Static progressive stretch of a stiff knee (seed 002, section V): the
//! orthosis pulls the seated patient's knee into flexion step by step with the
//! eq. (5) virtual spring, holds each step, stops raising once the joint
//! resists more than a set torque, holds there, then releases to extension.

let start      = param("start_deg", 20.0, #{ min: 0.0, max: 60.0, unit: "deg", doc: "first target angle" });
let step       = param("step_deg", 5.0, #{ min: 1.0, max: 15.0, unit: "deg", doc: "flexion added per step" });
let max_flex   = param("max_flexion_deg", 90.0, #{ min: 10.0, max: 115.0, unit: "deg", doc: "highest target angle" });
let hold       = param("hold_s", 20.0, #{ min: 5.0, max: 300.0, unit: "s", doc: "hold at each step" });
let resistance = param("resistance_nm", 12.0, #{ min: 2.0, max: 30.0, unit: "Nm", doc: "stop raising above this resistance torque" });
let ramp       = param("ramp_s", 6.0, #{ min: 1.0, max: 60.0, unit: "s", doc: "duration of each step's ramp" });
let final_hold = param("final_hold_s", 30.0, #{ min: 0.0, max: 600.0, unit: "s", doc: "hold at the last step reached" });

let knee = device("knee");
activity("seated");
knee.limit("angle", 0.0, max_flex + 5.0);
knee.limit("torque", -25.0, 25.0);
knee.stiffness = 0.5;
knee.mode = "position";

phase("approach", || knee.move_to(start, ramp));

let target = start;
let stopped_on_resistance = false;
phase("stretch", || {
    while target < max_flex && !stopped_on_resistance {
        target = min(target + step, max_flex);
        knee.move_to(target, ramp);
        // The joint's resistance is what the spring pulls with, eq. (5):
        // the torque sensor also reads the shank's weight, which the
        // position mode carries as it was when the mode was entered.
        let hit = wait_until(|| knee.tau_ref > resistance, hold);
        if hit {
            mark(`resistance ${fmt(knee.tau_ref, 1)} Nm at ${fmt(knee.angle, 1)} deg`);
            stopped_on_resistance = true;
        }
    }
});

phase("final hold", || {
    // Back off one step if the joint resisted, then hold.
    if stopped_on_resistance {
        target = max(target - step, start);
        knee.move_to(target, ramp);
    }
    wait(final_hold);
});
log(`stretch reached ${fmt(knee.angle, 1)} deg (target ${target} deg)`);

// Release back to the first target: the spring is soft (a seated shank
// rests where its weight and the spring balance), so a release to full
// extension would end far from its reference. move_to returns how far the
// knee ended from it.
phase("release", || {
    let off = knee.move_to(start, 2.0 * ramp);
    if off > 2.0 {
        log(`released to ${fmt(knee.angle, 1)} deg, ${fmt(off, 1)} deg short of ${start} deg: the shank's weight holds it there`);
    }
});
