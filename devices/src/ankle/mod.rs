//! The `ankle` device kind: the tripod with an extra yaw axis of seed 004
//! (Syrseloudis & Emiris), for ankle range-of-motion exercises.

pub mod kinematics;
