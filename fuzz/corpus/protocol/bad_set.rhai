// expect-exit: 2
// expect-args: --set hold=3
// expect-stderr: --set hold: 
// expect-stderr: it declares: hold_s
let hold = param("hold_s", 30.0, #{ min: 5.0, max: 300.0, unit: "s" });
let knee = device("knee");
wait(hold);
