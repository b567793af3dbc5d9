// expect-exit: 5
// expect-stderr: calibrate(secs)
// expect-stderr: 4:
// expect-stderr-absent: panicked
// support follows calibrated foot pressures: refused before calibrate().
let mw = device("moonwalker");
activity("standing");
mw.mode = "support";
wait(5.0);
