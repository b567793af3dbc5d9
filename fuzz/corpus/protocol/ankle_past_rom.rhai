//! Asks the post-sprain ankle for more inversion than its profile allows.
let ank = device("ankle");
activity("seated");
ank.mode = "position";
ank.move_to(0.0, -18.0, 2.0);
wait(1.0);
ank.move_to(0.0, 0.0, 2.0);
