//! wayguard-forecast: the danger forecaster (work in progress).
