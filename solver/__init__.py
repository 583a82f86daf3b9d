"""One scene of the shot jet: validated scene in, result out."""
