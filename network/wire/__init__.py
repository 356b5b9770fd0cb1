"""What travels between processes: key expressions, the state-message codec, the control protocol."""
