//! # rwm-imaginer
//!
//! Rolling a policy out inside a learned world model (SPEC section 6).
#![warn(missing_docs)]
