// expect-exit: 2
// expect-args: --set hold_s=30 --set hold_s=40
// expect-stderr: --set hold_s: given twice (30 and 40); give each parameter once
let hold = param("hold_s", 30.0, #{ min: 5.0, max: 300.0, unit: "s" });
let knee = device("knee");
wait(hold);
