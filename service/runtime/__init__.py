"""Learned models at serving time: ``onnx_model`` wraps one onnxruntime session and its card;
``model_slots`` loads the set a server runs with."""
