// expect-exit: 2
// expect-args: --set repetitions=2.5
// expect-stderr: --set repetitions=2.5: repetitions takes whole numbers (its default is one)
let reps = param("repetitions", 2, #{ min: 1, max: 10 });
let knee = device("knee");
knee.mode = "position";
for r in 0..reps { knee.move_to(30.0, 1.0); knee.move_to(10.0, 1.0); }
