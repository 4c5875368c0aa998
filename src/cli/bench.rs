//! `faultmargin bench …`: measured speed against error (see `faultmargin::bench`).
