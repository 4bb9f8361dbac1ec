//! PPO and networks (not built yet: see the issue tracker).
