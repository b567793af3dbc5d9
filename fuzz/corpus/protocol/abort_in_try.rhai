// expect-exit: 4
// expect-stdout: outcome    aborted
// expect-stderr-absent: panicked
// abort() cannot be caught: the motion after the catch never starts.
let knee = device("knee");
knee.mode = "position";
try {
    abort("therapist asked to stop");
} catch (e) {
    log("caught");
}
knee.move_to(60.0, 1.0);
