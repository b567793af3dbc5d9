// expect-exit: 5
// expect-stderr: runaway_string.rhai:6:
// expect-stderr: Length of string
let knee = device("knee");
let s = "stretch";
loop { s += s; }
