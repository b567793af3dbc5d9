// expect-exit: 5
// expect-stdout: outcome    script_limit
// expect-stdout: log: 8192 bytes of text, more than the 4096 one event may record
let knee = device("knee");
let s = "x";
for i in 0..13 { s += s; }
log(s);
