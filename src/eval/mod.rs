//! Evaluation as Monodepth2 does it: `kitti` (Eigen and improved ground-truth depth
//! evaluation), `kitti_gt` (the ground truth: LiDAR projection, export, npz files), `make3d`
//! (Test134), `pose` (odometry ATE); `metrics` owns the depth masks, median scaling, mean/std
//! and the seven metrics that all of them (and training validation) use.

pub mod kitti;
pub mod kitti_gt;
pub mod make3d;
pub mod metrics;
pub mod pose;
