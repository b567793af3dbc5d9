// expect-exit: 5
// expect-stderr: wrong_type.rhai:5:
// expect-stderr: knee.stiffness must be a number (Nm/deg), got string
let knee = device("knee");
knee.stiffness = "soft";
