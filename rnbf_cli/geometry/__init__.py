"""Camera model, rays and pose maths shared by readers, renderer and trainer."""
