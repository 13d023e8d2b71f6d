//! ICP grasp-part matching (not built yet).
