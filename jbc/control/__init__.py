"""Control: the controller protocol, rule-based controllers, the closed-loop runner."""
