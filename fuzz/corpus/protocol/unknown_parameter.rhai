// expect-exit: 5
// expect-stderr: unknown_parameter.rhai:5:
// expect-stderr: knee has no parameter `stifness`; parameters: stiffness, damping
let knee = device("knee");
knee.stifness = 0.5;
