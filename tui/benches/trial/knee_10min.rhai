//! Ten minutes of knee flexion cycles (the trial bench's protocol): twenty
//! slow swings between 10 and 40 deg with holds, the same length for every
//! patient whatever the knee's stiffness.
let knee = device("knee");
activity("seated");
knee.mode = "position";
phase("cycles", || {
    for i in 0..20 {
        knee.move_to(40.0, 10.0);
        wait(5.0);
        knee.move_to(10.0, 10.0);
        wait(5.0);
    }
});
