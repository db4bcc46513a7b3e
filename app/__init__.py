"""The application layer: command line now, the Gradio app and 3D/rerun views later."""
