// expect-exit: 2
// expect-stderr: unknown_device.rhai:4:12
// expect-stderr: unknown device "kne": the simulated session has the device kinds knee
let knee = device("kne");
knee.mode = "position";
