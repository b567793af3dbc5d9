//! Asks for more flexion than its own limit allows: the target is clamped.
let knee = device("knee");
knee.limit("angle", 0.0, 40.0);
knee.mode = "position";
knee.move_to(60.0, 4.0);
wait(5.0);
