//! # hpsg-calib — geometry between camera pixels and robot commands (work in progress)
