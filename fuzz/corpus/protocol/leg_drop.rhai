//! Leaves a relaxed seated leg free in transparent mode: it drops like a
//! pendulum faster than the speed envelope, and the supervisor stops.
let knee = device("knee");
knee.limit("velocity", -150.0, 150.0);
knee.mode = "transparent";
wait(5.0);
