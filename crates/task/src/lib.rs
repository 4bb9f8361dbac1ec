//! The recovery task (not built yet: see the issue tracker).
