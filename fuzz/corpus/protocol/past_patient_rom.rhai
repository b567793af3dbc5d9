//! Asks for more flexion than the patient's range of motion: clamped to the profile.
let knee = device("knee");
knee.mode = "position";
knee.stiffness = 2.0;
knee.move_to(100.0, 5.0);
wait(5.0);
