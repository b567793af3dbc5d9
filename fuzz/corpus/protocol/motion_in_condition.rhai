// expect-exit: 5
// expect-stderr: 7:32: error: move_to cannot be called inside a wait_until condition
// A motion inside a condition is refused before it starts (it used to move
// the knee once per evaluation and exit 0).
let knee = device("knee");
knee.mode = "position";
let hit = wait_until(|| { knee.move_to(60.0, 0.5); false }, 3.0);
