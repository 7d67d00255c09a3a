"""Learned models at serving time: ``onnx_model`` wraps one onnxruntime session and its card;
``success`` reads the success calibration (ranking score -> p_success); ``model_slots`` loads
the set a server runs with."""
