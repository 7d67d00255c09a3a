"""GraphGrasp (the GraphGrasp paper, Sec. 3.3-3.6): network, loss and ONNX export; training only."""
