//! What runs on a robot's computer: a trained policy driving a robot at its control rate
//! ([`runner`]), the [`watchdog`] that holds the default pose on a fault, and faults made
//! on purpose ([`fault_injection`]) to watch it without hardware.
pub(crate) mod fault_injection;
pub(crate) mod runner;
pub(crate) mod watchdog;
