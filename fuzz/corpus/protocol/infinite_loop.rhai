// expect-exit: 5
// expect-stderr: operations without letting session time pass
let knee = device("knee");
knee.mode = "position";
let n = 0;
loop { n += 1; }
