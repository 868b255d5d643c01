//! GA (todo)
