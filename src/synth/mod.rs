//! Synthetic Replace-task sessions in real device formats (to be written).
