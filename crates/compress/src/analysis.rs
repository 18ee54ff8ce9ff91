//! Analysis data for `relight analyze` (DESIGN §5.6).
