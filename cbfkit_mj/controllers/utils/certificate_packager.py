"""Paper import path ``cbfkit.controllers.utils.certificate_packager`` (Listing 3)."""

from cbfkit_mj.certificates.package import (
    CertificateCollection,
    certificate_package,
    concatenate_certificates,
)

__all__ = ["certificate_package", "concatenate_certificates", "CertificateCollection"]
