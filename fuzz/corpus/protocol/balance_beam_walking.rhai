//! Beam walking with lateral balance assistance (seed 003, section 2.2): the
//! walker places both feet on a line on the treadmill for 2 minutes at
//! 3 km/h while the pelvis robot uprights them, open-loop, whenever the
//! extrapolated centre of mass leaves the one-foot base of support. The last
//! 30 s are evaluated, as in the study.

let bos        = param("bos_width_m", 0.12, #{ min: 0.04, max: 0.40, unit: "m", doc: "base of support width u (one foot on a line)" });
let force      = param("preferred_force_n", 100.0, #{ min: 10.0, max: 250.0, unit: "N", doc: "preferred plateau force F_c" });
let ramp       = param("ramp_s", 0.15, #{ min: 0.02, max: 0.5, unit: "s", doc: "ramp time T_r of the trapezoid" });
let refractory = param("refractory_s", 0.2, #{ min: 0.0, max: 2.0, unit: "s", doc: "pause after each intervention" });
let walk       = param("walk_s", 120.0, #{ min: 30.0, max: 1200.0, unit: "s", doc: "beam walking time" });
let window     = param("evaluate_last_s", 30.0, #{ min: 5.0, max: 600.0, unit: "s", doc: "evaluated at the end of the walk" });

let pelvis = device("balance");
pelvis.bos_width = bos;
pelvis.preferred_force = force;
pelvis.ramp_time = ramp;
pelvis.refractory = refractory;
pelvis.limit("position", -0.15, 0.15);

activity("standing");
phase("quiet standing", || wait(5.0));

pelvis.mode = "uprighting";
activity("walking");
phase("beam walking", || wait(max(walk - window, 0.0)));

pelvis.evaluate = 1.0;
phase("evaluation", || wait(min(window, walk)));
pelvis.evaluate = 0.0;
log(`interventions ${fmt(pelvis.interventions, 0)}: ${fmt(pelvis.success, 0)} successful, ${fmt(pelvis.too_weak, 0)} too weak, ${fmt(pelvis.too_strong, 0)} too strong`);

// Step off the beam with the assistance still on; transparent only once standing.
activity("standing");
phase("cool-down", || wait(5.0));
pelvis.mode = "transparent";
wait(1.0);
