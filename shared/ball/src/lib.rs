//! The ball-throwing task: arm kinematics, ballistic flight over the landscape, outcome, true reward, reward ceiling
