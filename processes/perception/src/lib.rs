//! The perception process of the prefhrl pipeline: library state machine plus a thin main
