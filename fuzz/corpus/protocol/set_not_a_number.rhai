// expect-exit: 2
// expect-args: --set hold_s=abc
// expect-stderr: --set hold_s=abc: `abc` is not a number
let hold = param("hold_s", 30.0, #{ min: 5.0, max: 300.0, unit: "s" });
let knee = device("knee");
wait(hold);
