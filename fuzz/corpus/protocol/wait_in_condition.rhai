// expect-exit: 5
// expect-stderr: 9:5: error: wait() cannot be called inside a wait_until condition
// A condition only tests the state: letting time pass inside one is refused
// where it is written (it used to return after 100 s).
let knee = device("knee");
knee.mode = "position";
knee.move_to(20.0, 1.0);
let hit = wait_until(|| {
    wait(100.0);
    false
}, 1.0);
