//! The simulated grasping task (not built yet).
