//! Ankle range-of-motion exercises on the tripod platform (seed 004):
//! dorsi/plantarflexion and inversion/eversion repetitions with the amplitude
//! raised gradually inside the patient's range, a slow circumduction, then an
//! assessment that moves towards each end until the joint resists more than
//! a set torque and records the angle reached.

let reps       = param("repetitions", 2, #{ min: 1, max: 10, unit: "1", doc: "repetitions per amplitude" });
let dp_amp     = param("dorsi_amplitude_deg", 20.0, #{ min: 5.0, max: 40.0, unit: "deg", doc: "largest dorsi/plantar amplitude" });
let ie_amp     = param("eversion_amplitude_deg", 15.0, #{ min: 3.0, max: 20.0, unit: "deg", doc: "largest inversion/eversion amplitude" });
let speed      = param("speed_deg_s", 15.0, #{ min: 2.0, max: 60.0, unit: "deg/s", doc: "exercise speed" });
let resistance = param("resistance_nm", 6.0, #{ min: 1.0, max: 40.0, unit: "Nm", doc: "assessment: stop at this resistance" });

let ank = device("ankle");
activity("seated");
ank.mode = "position";
ank.max_speed = speed;

fn swing(ank, axis, amp, speed) {
    let t = amp / speed;
    // The exercise and the assessment work in the patient's own range: the
    // envelope meant is the patient profile's, not a narrower one.
    // thera: allow(W001)
    if axis == 0 { ank.move_to(amp, 0.0, t); ank.move_to(-amp, 0.0, 2.0 * t); ank.move_to(0.0, 0.0, t); }
    else { ank.move_to(0.0, amp, t); ank.move_to(0.0, -amp, 2.0 * t); ank.move_to(0.0, 0.0, t); }
}

phase("dorsi/plantar", || {
    for k in 1..=3 {
        let amp = dp_amp * k / 3.0;
        for r in 0..reps { swing(ank, 0, amp, speed); }
    }
});

phase("inversion/eversion", || {
    for k in 1..=3 {
        let amp = ie_amp * k / 3.0;
        for r in 0..reps { swing(ank, 1, amp, speed); }
    }
});

phase("circumduction", || {
    let n = 24;
    let step_s = 2.0 * 3.14159 * (dp_amp * 0.6) / speed / n;
    for i in 0..=n {
        let a = 2.0 * 3.14159 * i / n;
        ank.move_to(0.6 * dp_amp * a.cos(), 0.6 * ie_amp * a.sin(), step_s);
    }
    ank.move_to(0.0, 0.0, 1.0);
});

// Assessment: towards each end in 1-degree steps until the joint resists
// more than `resistance`, or the envelope stops the reference. Returns the
// angle reached and what ended the range: the patient's resistance or the
// envelope's clamp (then the joint's own end lies beyond the envelope).
fn probe(ank, axis, dir, resistance) {
    let reached = 0.0;
    let last_ref = 0.0;
    let tq = 0.0;
    let why = "the step limit";
    for d in 1..45 {
        let target = dir * d;
        if axis == 0 { ank.move_to(target, 0.0, 0.2); } else { ank.move_to(0.0, target, 0.2); }
        wait(0.3);
        tq = if axis == 0 { ank.torque_dp } else { ank.torque_ie };
        let rf = if axis == 0 { ank.ref_dorsi } else { ank.ref_eversion };
        reached = if axis == 0 { ank.dorsi } else { ank.eversion };
        if dir * tq > resistance {
            why = `the patient's resistance (${fmt(abs(tq), 1)} Nm)`;
            break;
        }
        if d > 1 && abs(rf - last_ref) < 0.1 {
            why = `the envelope's clamp (resistance only ${fmt(abs(tq), 1)} of ${fmt(resistance, 1)} Nm)`;
            break;
        }
        last_ref = rf;
    }
    ank.move_to(0.0, 0.0, 2.0);
    [reached, why]
}

phase("assessment", || {
    for end in [[0, 1.0, "dorsiflexion"], [0, -1.0, "plantarflexion"], [1, 1.0, "eversion"], [1, -1.0, "inversion"]] {
        let r = probe(ank, end[0], end[1], resistance);
        mark(`${end[2]} reached ${fmt(r[0], 1)} deg, ended by ${r[1]}`);
    }
});
