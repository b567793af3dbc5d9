//! Supported walking with MoonWalker (seed 000): calibrate the foot pressure
//! sensors while the walker shifts weight, then walk on level ground with the
//! beam sharing the balancer's force towards the stance leg, climb a flight
//! of stairs and come back down, and cool down on level ground.

let tau      = param("tau", 0.15, #{ min: 0.0, max: 0.5, unit: "1", doc: "step width of f(eta), eq. (14)" });
let calib_s  = param("calibration_s", 10.0, #{ min: 4.0, max: 60.0, unit: "s", doc: "weight shifting for the calibration" });
let level_s  = param("level_s", 40.0, #{ min: 5.0, max: 600.0, unit: "s", doc: "level walking" });
let stairs_s = param("stairs_s", 12.0, #{ min: 2.0, max: 60.0, unit: "s", doc: "each way on the stairs" });
let cool_s   = param("cooldown_s", 15.0, #{ min: 0.0, max: 300.0, unit: "s", doc: "level walking after the stairs" });

let mw = device("moonwalker");
mw.tau = tau;

activity("standing");
mw.mode = "center";
phase("calibration", || mw.calibrate(calib_s));
mw.mode = "support";

mw.segment = 0;
activity("walking");
phase("level walking", || wait(level_s));

mw.segment = 1;
activity("stairs_up");
phase("stairs up", || wait(stairs_s));

mw.segment = 3;
activity("standing");
phase("landing", || wait(3.0));

mw.segment = 2;
activity("stairs_down");
phase("stairs down", || wait(stairs_s));

mw.segment = 0;
activity("walking");
phase("cool-down", || wait(cool_s));

activity("standing");
mw.mode = "center";
wait(2.0);
log(`actuator work ${fmt(mw.work, 1)} J`);
