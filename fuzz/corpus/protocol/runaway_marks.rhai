// expect-exit: 5
// expect-stdout: outcome    script_limit
// expect-stdout: mark: the script has recorded 1048576 bytes of text, all a session may record
// A loop of 4 KiB marks is stopped once it has recorded 1 MiB, like any
// other sandbox limit (it used to grow until the OOM killer came).
let knee = device("knee");
let s = "x";
for i in 0..12 { s += s; }
loop { mark(s); }
