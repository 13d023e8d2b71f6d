//! Contextual REPS for linear-Gaussian lower-level policies
