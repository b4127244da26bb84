//! MuJoCo simulation for bicql: a safe MuJoCo 2.2.2 layer and the four Gymnasium v4 tasks.
pub mod sim;
