"""Networks: the actor-critic, its action distributions, normalisers, CNN encoders, init and flat buffers."""
