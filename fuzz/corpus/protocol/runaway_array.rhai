// expect-exit: 5
// expect-stderr: runaway_array.rhai:6:
// expect-stderr: Size of array
let knee = device("knee");
let a = [1, 2, 3];
loop { a += a; }
