// expect-exit: 2
// expect-args: --set hold_s=400
// expect-stderr: --set hold_s=400 is out of range: hold_s accepts 5 to 300 s (declared at
let hold = param("hold_s", 30.0, #{ min: 5.0, max: 300.0, unit: "s" });
let knee = device("knee");
knee.mode = "position";
knee.move_to(40.0, 2.0);
wait(hold);
