//! A protocol whose texts carry terminal control characters: the report
//! shows them escaped, the recording keeps them exactly.
let knee = device("knee");
log("\x1b]0;pwned\x07");
mark("line one\rOVERWRITTEN");
wait(0.1);
