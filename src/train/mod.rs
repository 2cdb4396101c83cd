//! Learners, FlexDiff, CGRPA and the training loop. Tensors stay in this module.

pub mod flexdiff;
pub mod torch_env;
