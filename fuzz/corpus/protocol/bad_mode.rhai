// expect-exit: 5
// expect-stderr: bad_mode.rhai:5:
// expect-stderr: knee has no mode "positon"; modes: hold, transparent, position, assist
let knee = device("knee");
knee.mode = "positon";
