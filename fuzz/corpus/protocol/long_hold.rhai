//! Holds the knee for a minute (used to interrupt a real-time session).
let knee = device("knee");
knee.mode = "position";
phase("hold", || {
    knee.move_to(30.0, 3.0);
    wait(60.0);
});
