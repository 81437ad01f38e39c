"""The OCRA loss terms and the objective FK -> loss with autograd's gradient: the one torch definition."""
