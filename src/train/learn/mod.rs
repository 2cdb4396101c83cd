//! Learning, where the tensors live: the agent network, the mixers, CGRPA's terms, the
//! optimisers, the replay buffer and the learner that puts them together.

pub mod arithmetic;
pub mod buffer;
pub mod cgrpa;
pub mod device;
pub mod fused_cgrpa;
pub mod learner;
pub mod mixers;
pub mod nets;
pub mod optim;
pub mod synthetic;
pub mod torch_env;
