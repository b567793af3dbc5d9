//! Walking with the flexion-assist trigger of seed 002 (Table II): a
//! transparent baseline first (zero interaction torque), then the orthosis
//! detects each flexion from the joint velocity and adds a triangular flexion
//! torque, then a transparent cool-down standing still.

let baseline = param("baseline_s", 20.0, #{ min: 5.0, max: 600.0, unit: "s", doc: "transparent walking before the assist" });
let assisted = param("assist_s", 40.0, #{ min: 5.0, max: 1800.0, unit: "s", doc: "walking with the flexion assist" });
let torque   = param("flex_torque_nm", 6.0, #{ min: 0.0, max: 15.0, unit: "Nm", doc: "peak of the triangular assist torque" });
let duration = param("flex_duration_s", 0.25, #{ min: 0.05, max: 1.0, unit: "s", doc: "duration of the assist triangle" });

let knee = device("knee");
knee.limit("torque", -30.0, 30.0);
knee.mode = "transparent";

phase("baseline", || {
    activity("walking");
    wait(baseline);
});
log(`baseline: peak interaction torque stays small in transparent mode (now ${fmt(knee.torque, 2)} Nm)`);

phase("assisted walking", || {
    knee.flex_torque = torque;
    knee.flex_duration = duration;
    knee.mode = "assist";
    let before = knee.assists;
    wait(assisted);
    log(`assists triggered: ${fmt(knee.assists - before, 0)}`);
});

phase("cool-down", || {
    knee.mode = "transparent";
    activity("standing");
    wait(5.0);
});
