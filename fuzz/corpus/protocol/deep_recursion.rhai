// expect-exit: 5
// expect-stderr: call depth
fn dive(n) { dive(n + 1) }
let knee = device("knee");
dive(0);
