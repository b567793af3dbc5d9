//! A seated shank under the soft eq. (5) spring: a move to full extension
//! ends far from its reference, and move_to says by how much.
let knee = device("knee");
activity("seated");
knee.mode = "position";
let off = knee.move_to(0.0, 2.0);
log(`off ${fmt(off, 3)} deg at ${fmt(knee.angle, 3)} deg`);
if off < 2.0 { abort("the knee was expected to end off its reference"); }
