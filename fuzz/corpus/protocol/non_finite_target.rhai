// expect-exit: 5
// expect-stderr: non_finite_target.rhai:7:
// expect-stderr: argument 1 (target_deg) must be a finite number, got NaN
let knee = device("knee");
knee.mode = "position";
let bad = 0.0 / 0.0;
knee.move_to(bad, 2.0);
