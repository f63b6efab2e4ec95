//! Reading and writing the UAI inference-competition format (in progress).
