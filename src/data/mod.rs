//! Trajectory data: the canonical table (`trajectory`), and the polars queries over it
//! (`inspect`). Readers and writers for other formats (LeRobot, MCAP) plug in here.

pub mod inspect;
pub mod scalars;
pub mod trajectory;
