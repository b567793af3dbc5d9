// expect-exit: 7
// expect-args: --max-duration 30
// expect-stdout: session_time_limit
let knee = device("knee");
knee.mode = "position";
loop { wait(1.0); }
