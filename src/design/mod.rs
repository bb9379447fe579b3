//! Suspension design: the LQR of the report (eq. 25–35) and the passive
//! spring/damper optimiser (eq. 23–24).
pub mod lqr;
pub mod passive;
