// expect-exit: 2
// expect-stderr: syntax_error.rhai:6:
// expect-stderr: syntax error
let knee = device("knee");
knee.mode = "position";
knee.move_to(20.0, 2.0;
