"""Nerfel decoder and volume rendering (paper sections 3-4, supplementary "Implementation Details").

A Nerfel is a latent code whose radiance field fills the sphere of radius ``r_s``
around the origin of its canonical frame.  Typical use::

    from nerfels.render import DecoderConfig, NerfelDecoder, RenderConfig, render_nerfels

    decoder = NerfelDecoder(DecoderConfig.preset("cpu"))
    out = render_nerfels(decoder, codes, T_nerfel_cam, rays_o, rays_d, RenderConfig.preset("cpu")).final
    image = out.rgb + (1 - out.alpha[..., None]) * background   # premultiplied colour

``render_rays`` renders rays already in one Nerfel's frame (training);
``nerfels.render.reference`` holds the slow per-ray reference the tests compare with.
"""

from nerfels.render.decoder import DecoderConfig, NerfelDecoder, NerfelMLP, RadianceField
from nerfels.render.encoding import encoding_dim, positional_encoding
from nerfels.render.sampling import bin_edges, intersect_sphere, sample_intervals, sample_pdf, stratified_samples
from nerfels.render.volume import RenderConfig, RenderOutput, RenderResult, render_nerfels, render_rays, weight_spread

__all__ = [
    "DecoderConfig", "NerfelDecoder", "NerfelMLP", "RadianceField", "encoding_dim", "positional_encoding",
    "bin_edges", "intersect_sphere", "sample_intervals", "sample_pdf", "stratified_samples", "RenderConfig",
    "RenderOutput", "RenderResult", "render_nerfels", "render_rays", "weight_spread",
]
