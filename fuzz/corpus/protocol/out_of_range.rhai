// expect-exit: 5
// expect-stderr: out_of_range.rhai:5:
// expect-stderr: knee.stiffness = 5 is out of range: accepts 0.05 to 2 Nm/deg
let knee = device("knee");
knee.stiffness = 5.0;
