//! Every device kind in one session for a given number of minutes (the
//! resident-memory bench): the knee holds a flexion, the ankle swings
//! slowly, the balance device assists walking, the MoonWalker supports it.
let minutes = param("minutes", 60.0, #{ min: 0.1, max: 240.0, unit: "min", doc: "session length" });

let knee = device("knee");
let ank = device("ankle");
let pelvis = device("balance");
let mw = device("moonwalker");

knee.mode = "position";
ank.mode = "position";
ank.max_speed = 10.0;
activity("standing");
mw.mode = "center";
phase("calibration", || mw.calibrate(10.0));
mw.mode = "support";
pelvis.mode = "uprighting";
activity("walking");

phase("all four", || {
    knee.move_to(20.0, 3.0);
    let t_end = minutes * 60.0;
    while now() < t_end {
        ank.move_to(8.0, 0.0, 4.0);
        ank.move_to(-8.0, 0.0, 8.0);
        ank.move_to(0.0, 0.0, 4.0);
    }
});
phase("ending", || {
    knee.move_to(0.0, 3.0);
    activity("standing");
    mw.mode = "center";
    pelvis.mode = "transparent";
    wait(3.0);
});
